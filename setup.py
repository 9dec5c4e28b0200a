"""ament_python set-up of ck_attitude_monitor (ROS 2 Jazzy)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ck_attitude_monitor'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={'ck_attitude_monitor.core': ['data/*.npz']},
    include_package_data=True,
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
    ],
    # rclpy and the message packages come from the ROS distribution (or the ros-jazzy-* wheels
    # in requirements.txt); listing them here would shadow a real ROS install.
    install_requires=['setuptools', 'numpy', 'mcap'],
    zip_safe=True,
    maintainer='ck_attitude_monitor developers',
    maintainer_email='dev@ck-attitude.invalid',
    description='Live trust bound for gyro-integrated attitude (Krobka & Sviridov, 1982).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            f'attitude_monitor = {PACKAGE}.ros.node:main',
            f'ck-attitude-monitor = {PACKAGE}.ros.node:main',
            f'ck-attitude = {PACKAGE}.cli:main',
        ],
    },
)
