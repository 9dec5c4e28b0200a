"""ament_python set-up of ck_attitude_monitor (ROS 2 Jazzy)."""

from glob import glob

from setuptools import Extension, find_packages, setup

PACKAGE = 'ck_attitude_monitor'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    # the compiled kernels of the integrator and of the error budget; without a compiler the
    # package still works (numpy / Python paths), see core/integrator.py and core/budget.py
    # (no FMA contraction: the kernels repeat the Python formulas' rounding, element by element
    # in _budget.c's vector loops; no errno from sqrt, so that it vectorises)
    ext_modules=[Extension(f'ck_attitude_monitor.core.{name}',
                           [f'ck_attitude_monitor/core/{name}.c'],
                           extra_compile_args=flags, optional=True)
                 for name, flags in (('_kernel', ['-O2', '-ffp-contract=off']),
                                     ('_budget', ['-O3', '-ffp-contract=off',
                                                  '-fno-math-errno']))],
    package_data={'ck_attitude_monitor.core': ['data/*.npz']},
    include_package_data=True,
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
    ],
    # rclpy and the message packages come from the ROS distribution (or the ros-jazzy-* wheels
    # in requirements.txt); listing them here would shadow a real ROS install.
    install_requires=['setuptools', 'numpy', 'mcap', 'PyYAML', 'rosbags', 'allantools'],
    # optional features, imported only when used: analyze --scheduler/--report .parquet, and the
    # AHRS reference of the real recording's conversion (scripts/fusion_csv_to_bag.py)
    extras_require={'fleet': ['dask[distributed]', 'pyarrow'], 'recording': ['imufusion']},
    zip_safe=False,
    maintainer='ck_attitude_monitor developers',
    maintainer_email='dev@ck-attitude.invalid',
    description='Live trust bound for gyro-integrated attitude (Krobka & Sviridov, 1982).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            f'attitude_monitor = {PACKAGE}.ros.node:main',
            f'ck-attitude-monitor = {PACKAGE}.ros.node:main',
            f'ck-attitude = {PACKAGE}.tools.cli:main',
        ],
    },
)
