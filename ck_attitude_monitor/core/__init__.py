"""
The ROS-free core of ck_attitude_monitor: numpy only (a test scans the imports).

Krobka & Sviridov (1982): attitude as a Cayley-Klein matrix, gyro noise as an extra rate, the
second moment of the error angle as a series ``<phi^2> = M2 + M4 + ...``.
"""
