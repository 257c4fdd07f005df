from setuptools import find_packages, setup

package_name = 'pmsm_daq_bridge'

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
    description=('Plant side of the loop: simulated PMSM drive and the NI USB-6008 bridge '
                 'to a SEW MOVIDRIVE drive; nodes sim_plant and daq_bridge.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_plant = pmsm_daq_bridge.sim_plant_node:main',
            'daq_bridge = pmsm_daq_bridge.daq_bridge_node:main',
        ],
    },
)
