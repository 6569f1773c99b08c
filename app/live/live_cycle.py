"""The live core's cycle as one compiled call: ``ControlCore.cycle``'s reference, controller and
allocation (``control_core.cycle.live_sliding`` / ``live_rmrc``), where it models them.

The objects' path costs about 150 us a cycle in Python around some 10 us of arithmetic (the
trajectory's ``sample`` alone is a vectorised evaluation of one point; the jog, the outer loop,
the observation and the output are small objects each). This path keeps every array from cycle
to cycle and calls the kernels the objects call, in their order, on the objects' own state
arrays (``Jog.state``, ``OuterLoop.state``, the fuzzy rules, ``RMRC.command``), so the two paths
can take turns and give the same states (``tests/test_core.py``). The trajectory is sampled
``CHUNK`` cycles ahead, at the times the core's run clock will read (the same sums of dt), so a
cycle reads a row; the chunk is sampled again when the clock does not read what it expected.

It covers the sliding-mode controllers and RMRC with Eq. (12)'s allocation
(``compiled_loop.controller_supported``); anything else runs the objects.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from control_core.cycle import (APPROACH_BASE, HOLD_BASE, TABLE_BASE, live_rmrc,
                                live_sliding)
from control_core.laws import F_HAT, FORCE, SURFACE, SWITCHING
from control_core.controllers import RMRC
from control_core.trajectories import Trajectory

from app.loop.allocators import Antagonistic
from app.loop.compiled_loop import allocation_arguments, controller_supported, outer_arguments
from app.wire.messages import Mode

CHUNK = 100  # cycles of the trajectory sampled at once (about 40 us at 1 kHz: 0.4 us a cycle)
_NO_TIP = np.full(2, np.nan)


class LiveOutput(NamedTuple):
    """What ``ControlCore.cycle`` reads of a controller's output (views of this cycle's)."""

    force: np.ndarray
    f_hat: np.ndarray
    switching: np.ndarray
    s: np.ndarray


class LiveCycle:
    """The compiled path of one live core (its buffers, kept across cycles)."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.hold, self.approach = np.zeros(2), np.zeros(6)
        self.table, self.times = np.zeros((CHUNK, 3, 2)), np.full(CHUNK, np.nan)
        self.row, self.trajectory = CHUNK, None  # the next row; the trajectory sampled
        self.scratch, self.reference = np.zeros(2), np.zeros((3, 2))
        self.joint, self.out, self.command = np.zeros((3, 2)), np.zeros((7, 2)), np.zeros(4)
        self.output = LiveOutput(self.out[FORCE], self.out[F_HAT], self.out[SWITCHING],
                                 self.out[SURFACE])
        self._constants: tuple[object, object, tuple, tuple] | None = None

    def supports(self, controller: object, allocator: object) -> bool:
        """Whether this path models the controller and the allocation (checked every cycle:
        either may be swapped or patched between two)."""
        return type(allocator) is Antagonistic and controller_supported(controller) is None

    def cycle(self, core: object, q: np.ndarray, dq: np.ndarray,
              tip: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, LiveOutput]:
        """The tensions (a new array), the desired tip and the output of this cycle; raises
        ValueError where F_d is not finite (the core faults)."""
        mode, base, row = core.mode, HOLD_BASE, 0
        if mode == Mode.APPROACH:
            approach, base = core.approach, APPROACH_BASE
            self.approach[:2], self.approach[2:4] = approach.start, approach.delta
            self.approach[4], self.approach[5] = approach.duration, approach.elapsed
        elif mode == Mode.RUNNING:
            base, row = TABLE_BASE, self._row(core.trajectory, core.run_time)
        else:
            self.hold[:] = core.hold_point
        if not self._call(core.controller, core.allocator, core.jog, base, row, q, dq,
                          _NO_TIP if tip is None else tip):
            raise ValueError(f"generalized force is not finite: {self.command[:2].tolist()}")
        return self.command.copy(), self.reference[0], self.output

    def warm_up(self, controller: object, allocator: object, jog: object) -> None:
        """Load the kernels this path calls for ``controller`` (a spare: its state moves) before
        the loop starts: one cycle at rest."""
        if self.supports(controller, allocator):
            self._call(controller, allocator, jog, HOLD_BASE, 0, np.zeros(2), np.zeros(2),
                       _NO_TIP)
            self._constants = None

    def _call(self, controller: object, allocator: object, jog: object, base: int, row: int,
              q: np.ndarray, dq: np.ndarray, tip: np.ndarray) -> bool:
        constants = self._constants
        if constants is None or constants[0] is not controller or constants[1] is not allocator:
            outer = () if type(controller) is RMRC else outer_arguments(controller)
            constants = self._constants = (controller, allocator, outer,
                                           allocation_arguments(allocator))
        if type(controller) is RMRC:
            return live_rmrc(q, dq, tip, base, self.hold, self.approach, self.table, row,
                             jog.state, jog.max_rate_m_s, self.dt, controller.law_arguments,
                             controller.command, constants[3], self.scratch, self.reference,
                             self.out, self.command)
        return live_sliding(q, dq, tip, base, self.hold, self.approach, self.table, row,
                            jog.state, jog.max_rate_m_s, self.dt, constants[2],
                            controller.outer_loop.state, controller.law_arguments,
                            constants[3], self.scratch, self.reference, self.joint, self.out,
                            self.command)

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
