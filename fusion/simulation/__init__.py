"""Simulating a suit: the sensor signal model, motion to IMU signals, scripted motion, BVH reading."""
