import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'pmsm_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['data/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'launch'), glob('launch/*.py')),
        (os.path.join('share', package_name, 'config'),
         glob('config/*.yaml') + glob('config/*.json')),
        (os.path.join('share', package_name, 'config', 'profiles'),
         glob('config/profiles/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pmsm servo-drive maintainers',
    maintainer_email='pmsm-drive@example.org',
    description=('Launch files, node parameters, the graph launcher, the paper experiments, '
                 'the report and the pmsm command.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'pmsm = pmsm_bringup.cli:entry',
            'pmsm_loop = pmsm_bringup.composed_loop_node:main',
        ],
    },
)
