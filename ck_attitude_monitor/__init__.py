"""Gyro-integrated attitude with a live error bound (Krobka & Sviridov, 1982)."""
__version__ = '0.1.0'
