from setuptools import find_packages, setup

package_name = 'pmsm_acs_tuner'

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
    description=('Batched closed-loop simulation, step metrics, costs and the Ant Colony System '
                 'PID tuner; node acs_tuner.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'acs_tuner = pmsm_acs_tuner.acs_tuner_node:main',
            'drift_watch = pmsm_acs_tuner.drift_watch_node:main',
        ],
    },
)
