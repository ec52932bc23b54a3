"""imucap fusion: pure numpy maths, no I/O, threads, clocks or global state.

"The paper", wherever this package cites an equation or a figure by number (``paper eq. 17``):
P. Chen, Y. Kuang and J. Li, "Human Motion Capture Algorithm Based on Inertial Sensors",
Journal of Sensors, vol. 2016, Article ID 4343797, Hindawi, 2016 (doi:10.1155/2016/4343797).

Public entry points::

    from fusion import estimate_orientation
    q_world_sensor = estimate_orientation(gyr, acc, mag, rate_hz=100.0)

    from fusion.displacement import estimate_displacement
    q_world_sensor, p_world_m, stance = estimate_displacement(gyr, acc, rate_hz=200.0)
"""

from fusion.orientation import METHODS, OrientationFilter, estimate_orientation

__all__ = ["METHODS", "OrientationFilter", "estimate_orientation"]
