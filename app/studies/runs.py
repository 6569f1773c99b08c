"""What a study's run is: its specification (``RunSpec``), its scored result (``RunResult``)
and the paper's fixed settings. The experiments make them, the reports read them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.loop.headless import RunLog

PERIODS = {"D1": 20.0, "D2": 10.0, "D3": 6.0}  # Section 3.4
LOADS_G = (50, 100)  # Tables 4 and 5
TRAJECTORIES = ("circle", "compound")
CYCLES = 2  # Section 3.1: "extended to include two cycles"; Appendix B keeps the same paths
MAX_RATE = 1000.0  # Hz: the plant integrates in steps of at most 1 ms, one or more per cycle
# Hz: every run again at this rate, the near-continuous reference beside the control rate's
# figure (the paper's simulation states no rate; its rig ran at 60 Hz)
REFERENCE_RATE = 1000.0


@dataclass(frozen=True)
class RunSpec:
    robot: str
    plant: str
    controller: str
    trajectory: str
    period: float = 20.0
    cycles: int = CYCLES
    load_g: float = 0.0
    load_mode: str = "constant"  # "constant" (Table 4) or "pulley" (Table 5)
    allocation: str = "antagonistic"  # or "single": no Eq. 12, tendon i alone (slack shown)
    seed: int = 0
    mu: float | None = None  # capstan coefficient of the plant (None: the robot file's)
    rate: float | None = None  # Hz, the control rate (None: the controller file's)
    reference: bool = False  # the near-continuous reference of a run (its own column)

    @property
    def name(self) -> str:
        parts = [self.trajectory, self.controller.replace("+", "-"), f"T{self.period:g}s"]
        if self.load_g:
            parts.append(f"{self.load_g:g}g-{self.load_mode}")
        if self.allocation != "antagonistic":
            parts.append(f"{self.allocation}-tendon")
        if self.mu is not None:
            parts.append(f"mu{self.mu:g}")
        if self.rate is not None:
            parts.append(f"{self.rate:g}Hz")
        if self.seed:
            parts.append(f"seed{self.seed}")
        return "_".join(parts)


@dataclass
class RunResult:
    spec: RunSpec
    log: RunLog | None  # None for a reference run sent back from a pool (its log is on disk)
    errors: np.ndarray  # m, |p_true - p_d| per cycle
    metrics: dict[str, float | None]
    slack_commands: int
    sidecar: dict = field(default_factory=dict)
    shape: np.ndarray | None = None  # m, (rows, points, 3): the plant's own backbone, if any

    @property
    def rate_hz(self) -> float:
        """The control rate it ran at (its header's)."""
        return float(self.sidecar["config"]["rate_hz"])
