"""The live core's cycle as one compiled call: ``ControlCore.cycle``'s sensor check, reference,
controller and allocation (``control_core.cycle.live_sliding`` / ``live_rmrc``), where it
models them.

The objects' path costs about 150 us a cycle in Python around some 10 us of arithmetic (the
trajectory's ``sample`` alone is a vectorised evaluation of one point; the jog, the outer loop,
the observation and the output are small objects each). This path keeps every array from cycle
to cycle and calls the kernels the objects call, in their order, on the objects' own state
arrays (``Jog.state``, ``OuterLoop.state``, the fuzzy rules, ``RMRC.command``), so the two paths
can take turns and give the same states (``tests/test_core.py``). The trajectory is sampled
``CHUNK`` cycles ahead, at the times the core's run clock will read (the same sums of dt), so a
cycle reads a row; the chunk is sampled again when the clock does not read what it expected.

Why the arguments are bound (``_Binding``): numba's dispatcher types every argument of every
call, and a tuple of ~30 arrays and floats (the controller's ``law_arguments``) costs it
microseconds each time - at 1 kHz, as much as the law's arithmetic. The kernel's arguments are
all objects this path keeps, so they are gathered and their compiled overload looked up once
per controller, allocator, jog or controller reset (each of which replaces some of them), and a
cycle writes its numbers into ``sensors`` and ``where`` and calls that overload with the one
tuple. The overload is the one the dispatcher itself would pick for those types
(``Dispatcher.compile``, which loads it from numba's cache like a call does); the types are
worked out at the warm-up, and a reset's new arguments of the same types find it again by
``_type_key`` (tens of microseconds, not numba's millisecond of typing).

It covers the sliding-mode controllers and RMRC with Eq. (12)'s allocation
(``compiled_loop.controller_supported``); anything else runs the objects.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from control_core.cycle import (APPROACH_BASE, HOLD_BASE, SENSORS, TABLE_BASE, live_rmrc,
                                live_sliding)
from control_core.laws import F_HAT, FORCE, SURFACE, SWITCHING
from control_core.controllers import RMRC
from control_core.trajectories import Trajectory

from app.loop.allocators import Antagonistic
from app.loop.compiled_loop import allocation_arguments, controller_supported, outer_arguments
from app.wire.messages import Mode

_APPROACH, _RUNNING = Mode.APPROACH, Mode.RUNNING  # (an enum member's lookup costs, on 3.11)
CHUNK = 100  # cycles of the trajectory sampled at once (about 40 us at 1 kHz: 0.4 us a cycle)


class LiveOutput(NamedTuple):
    """What ``ControlCore.cycle`` reads of a controller's output (views of this cycle's)."""

    force: np.ndarray
    f_hat: np.ndarray
    switching: np.ndarray
    s: np.ndarray


class _Binding(NamedTuple):
    """A kernel's arguments and its compiled overload for them, and what they were built from
    (the binding holds while each is the very object it was)."""

    sources: tuple
    call: Callable[..., int]
    arguments: tuple


class LiveCycle:
    """The compiled path of one live core (its buffers, kept across cycles)."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        # this cycle's inputs: the sensors (``control_core.cycle.SENSORS``), [base, row]
        self.sensors, self.where = np.zeros(SENSORS), np.zeros(2, dtype=np.int64)
        self.hold, self.approach = np.zeros(2), np.zeros(6)
        self.table, self.times = np.zeros((CHUNK, 3, 2)), np.full(CHUNK, np.nan)
        self.row, self.trajectory = CHUNK, None  # the next row; the trajectory sampled
        self.scratch, self.reference = np.zeros(2), np.zeros((3, 2))
        self.joint, self.out, self.command = np.zeros((3, 2)), np.zeros((7, 2)), np.zeros(4)
        self.output = LiveOutput(self.out[FORCE], self.out[F_HAT], self.out[SWITCHING],
                                 self.out[SURFACE])
        self._binding: _Binding | None = None
        self._calls: dict[tuple, Callable[..., int]] = {}  # overloads by the arguments' types

    def supports(self, controller: object, allocator: object) -> bool:
        """Whether this path models the controller and the allocation (checked every cycle:
        either may be swapped or patched between two)."""
        return type(allocator) is Antagonistic and controller_supported(controller) is None

    def cycle(self, core: object, q: np.ndarray, dq: np.ndarray, tensions: np.ndarray,
              tip: np.ndarray | None) -> int:
        """Run this cycle: ``control_core.cycle.LIVE_OK`` (the tensions in ``command``, the
        desired tip in ``reference[0]``, the output in ``output``), ``SENSORS_NOT_FINITE``
        (nothing stepped) or ``FORCE_NOT_FINITE`` (F_d in ``command[:2]``)."""
        mode, where = core.mode, self.where
        if mode is _APPROACH:
            where[0], where[1] = APPROACH_BASE, 0
            self.approach[:] = core.approach.state
        elif mode is _RUNNING:
            where[0], where[1] = TABLE_BASE, self._row(core.trajectory, core.run_time)
        else:
            where[0], where[1] = HOLD_BASE, 0
            self.hold[:] = core.hold_point
        sensors = self.sensors
        sensors[0:2], sensors[2:4], sensors[4:8] = q, dq, tensions
        if tip is None:
            sensors[8] = sensors[9] = math.nan  # no sample: the outer loop holds
        else:
            sensors[8:10] = tip
        binding = self._bind(core.controller, core.allocator, core.jog)
        return binding.call(*binding.arguments)

    def warm_up(self, controller: object, allocator: object, jog: object) -> None:
        """Load the kernels this path calls for ``controller`` (a spare: its state moves) before
        the loop starts: one cycle at rest."""
        if self.supports(controller, allocator):
            self.sensors[:8], self.sensors[8:] = 0.0, math.nan
            self.where[:] = HOLD_BASE, 0
            binding = self._bind(controller, allocator, jog)
            binding.call(*binding.arguments)
            self._binding = None

    def _bind(self, controller: object, allocator: object, jog: object) -> _Binding:
        """The kernel's arguments for these objects, built again where any was replaced."""
        rmrc = type(controller) is RMRC
        state = controller.command if rmrc else controller.outer_loop.state
        law_arguments, binding = controller.law_arguments, self._binding
        if binding is not None:
            bound = binding.sources
            if (controller is bound[0] and allocator is bound[1] and jog is bound[2]
                    and jog.state is bound[3] and law_arguments is bound[4]
                    and state is bound[5]):
                return binding
        sources = (controller, allocator, jog, jog.state, law_arguments, state)
        common = (self.sensors, self.where, self.hold, self.approach, self.table, jog.state,
                  float(jog.max_rate_m_s), float(self.dt))
        allocation = allocation_arguments(allocator)
        if rmrc:
            kernel = live_rmrc
            arguments = (*common, law_arguments, state, allocation, self.scratch,
                         self.reference, self.out, self.command)
        else:
            kernel = live_sliding
            arguments = (*common, outer_arguments(controller), state, law_arguments,
                         allocation, self.scratch, self.reference, self.joint, self.out,
                         self.command)
        # the overload a call with these arguments dispatches to (compiled or loaded once). A
        # controller's reset makes new arguments of the same types: numba's typeof of them
        # takes ~0.8 ms (its tuples are typed in Python), so the overload is kept by what
        # decides their types (``_type_key``), which takes microseconds.
        key = (kernel, _type_key(arguments))
        call = self._calls.get(key)
        if call is None:
            call = self._calls[key] = kernel.compile(tuple(kernel.typeof_pyval(a)
                                                           for a in arguments))
        self._binding = _Binding(sources, call, arguments)
        return self._binding

    def _row(self, trajectory: Trajectory, run_time: float) -> int:
        """The table's row sampled at ``run_time``, sampling the next chunk where needed."""
        row = self.row
        if not (trajectory is self.trajectory and row < CHUNK and self.times[row] == run_time):
            # the run clock's next readings: the same sequence of sums as ``_advance`` makes
            steps = np.full(CHUNK, self.dt)
            steps[0] = run_time
            np.cumsum(steps, out=self.times)
            positions, velocities, accelerations = trajectory.sample_many(self.times)
            self.table[:, 0], self.table[:, 1], self.table[:, 2] = (positions, velocities,
                                                                    accelerations)
            self.trajectory, row = trajectory, 0
        self.row = row + 1
        return row


def _type_key(value: object) -> object:
    """What numba's type of ``value`` as an argument depends on, for the kinds of values a live
    kernel takes (arrays, tuples, bools, ints, floats): equal keys, equal types. Anything else
    is keyed by its numba type itself (slow, but exact)."""
    kind = type(value)
    if kind is np.ndarray:
        flags = value.flags
        return (kind, value.dtype.str, value.ndim, flags.c_contiguous, flags.f_contiguous,
                flags.writeable, flags.aligned)
    if kind is tuple:
        return (kind, *map(_type_key, value))
    if kind is float or kind is bool:
        return kind
    if kind is int:  # numba types an int by its range
        return (kind, -2 ** 63 <= value < 2 ** 63)
    from numba import typeof

    return (kind, typeof(value))
