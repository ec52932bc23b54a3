"""Calibration maths: gyro bias, magnetometer, sensor-to-segment mounting, the whole procedure."""
