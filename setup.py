"""Build script of the calib3d_ros ament_python package."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'calib3d_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='calib3d_ros developers',
    maintainer_email='dev@calib3d.invalid',
    description='Continuous IMU calibration from natural motion, with drivers and dead reckoning',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'calibration_node = calib3d_ros.ros.calibration_node:main',
            'dead_reckoning_node = calib3d_ros.ros.dead_reckoning_node:main',
            'inemo_driver = calib3d_ros.ros.inemo_driver_node:main',
            'bodyguard_driver = calib3d_ros.ros.bodyguard_driver_node:main',
            'sim_board = calib3d_ros.ros.sim_board_node:main',
            'calib3d = calib3d_ros.__main__:main',
        ],
    },
)
