"""What every orientation method module provides (:data:`fusion.orientation.METHODS`).

A method is a module with a frozen ``Params``, a ``State`` holding one float row per node, and
four functions: ``init_state``, ``update`` (streaming), ``batch``, and ``kernel``, the compiled
loop that the other three, the live pipeline and session processing drive. The modules conform
structurally (:class:`typing.Protocol`; a module is an instance when it has these names), and
:func:`fusion.orientation.method_module` checks that when it loads one.

Arrays: inputs ``gyr`` rad/s, ``acc`` m/s^2, ``mag`` uT, all in the sensor frame; ``dt`` in s;
outputs ``q_world_sensor``, wxyz, world frame ENU.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["MethodParams", "MethodState", "OrientationKernel", "OrientationMethod"]


class MethodParams(Protocol):
    """A method's tuning: a frozen dataclass whose defaults are the method's defaults."""

    def as_array(self) -> np.ndarray:
        """The parameters as the float array ``(P,)`` the kernel reads (checked on the way:
        invalid values raise ``ValueError``)."""
        ...


class MethodState(Protocol):
    """The per-node filter state: ``rows (N, R)`` floats, all a node's memory in one row (so that
    a state can be saved as one array, and nodes added, removed or restarted row by row)."""

    rows: np.ndarray


class OrientationKernel(Protocol):
    """The compiled loop ``kernel(rows, params, gyr, acc, mag, has_mag, dt, out)``.

    ``rows (N, R)`` is the state, updated in place; ``params (P,)`` is ``Params.as_array()``;
    ``gyr, acc (T, N, 3)`` and ``mag (T, N, 3)`` (a dummy ``(1, 1, 3)`` when ``has_mag`` is
    false) C-contiguous float64; ``dt (T, N)`` s; ``out (T, N, 4)`` receives ``q_world_sensor``.
    :func:`fusion.math.kernel_io.run_batch` prepares the arrays and calls it.
    """

    def __call__(
        self,
        rows: np.ndarray,
        params: np.ndarray,
        gyr: np.ndarray,
        acc: np.ndarray,
        mag: np.ndarray,
        has_mag: bool,
        dt: np.ndarray,
        out: np.ndarray,
    ) -> None: ...


@runtime_checkable
class OrientationMethod(Protocol):
    """An orientation method module."""

    Params: type[MethodParams]
    """The frozen parameter dataclass; ``Params()`` gives the defaults."""
    State: type[MethodState]
    """The state class (``rows (N, R)``)."""
    kernel: OrientationKernel
    """The compiled loop over ``(T, N)`` samples (:class:`OrientationKernel`)."""

    def init_state(self, n_nodes: int, params: MethodParams = ...) -> MethodState:
        """A fresh state for ``n_nodes`` nodes (the first sample initialises each node)."""
        ...

    def update(self, state: MethodState, gyr, acc, mag, dt, params: MethodParams = ...) -> np.ndarray:
        """One time step for N nodes: ``gyr, acc, mag (N, 3)`` (``mag`` may be None), ``dt`` s,
        scalar or ``(N,)``; advances ``state`` and returns ``q_world_sensor (N, 4)``."""
        ...

    def batch(self, gyr, acc, mag, dt, params: MethodParams = ...) -> np.ndarray:
        """All samples from a fresh state: ``gyr, acc, mag (T, N, 3)`` (``mag`` may be None),
        ``dt (T, N)`` s; returns ``q_world_sensor (T, N, 4)``."""
        ...
