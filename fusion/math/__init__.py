"""Maths shared by the filters: quaternions, scalar kernels for numba, low-pass filters."""
