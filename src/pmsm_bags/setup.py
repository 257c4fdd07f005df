from setuptools import find_packages, setup

package_name = 'pmsm_bags'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='pmsm servo-drive maintainers',
    maintainer_email='pmsm-drive@example.org',
    description=('Recorded runs: rosbag2 bags with MCAP storage (write, read, recover), the '
                 'recorder, replay and live view nodes, the loop signals of a bag, replay-check '
                 'and step metrics.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'recorder = pmsm_bags.recorder_node:main',
            'replay = pmsm_bags.replay_node:main',
            'view = pmsm_bags.view_node:main',
        ],
    },
)
