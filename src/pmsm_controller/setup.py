from setuptools import find_packages, setup

package_name = 'pmsm_controller'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['data/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pmsm servo-drive maintainers',
    maintainer_email='pmsm-drive@example.org',
    description=('Discrete PID, fuzzy self-tuner and FSTOPID speed control law; '
                 'node fstpid_controller.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'fstpid_controller = pmsm_controller.fstpid_controller_node:main',
        ],
    },
)
