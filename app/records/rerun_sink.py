"""Runs in Rerun: a recorded run (``tdcr-run/1``) as a recording file (:func:`export_run`), and
the live states of the bus streamed to a viewer (:class:`LiveStream`).

Timeline ``time``: the run's ``t`` in integer nanoseconds (float durations round differently
between ``set_time`` and ``send_columns``). Entities:

* ``arm/backbone`` - the constant-curvature backbone of the encoders' q (the declared model's
  kinematics, labelled so), where the run has no shape of its own; ``arm/plant_backbone``
  instead where it has (the MuJoCo plant: a run log's ``shape*`` columns,
  ``app/records/shape_columns.py``, or a state's ``backbone``): the plant's own disks and tip, labelled
  with the plant. ``arm/tip`` the tracker's tip and ``arm/desired`` the reference, both drawn
  at the drawn backbone tip's height (the tracker gives x, y);
* ``error/tip_mm`` - |tip - desired| where both exist;
* ``q/1``, ``q/2`` (mm), ``dq/1``, ``dq/2`` (mm/s), ``tension/T1..T4`` and ``command/u1..u4``
  (N);
* the controller's insides (``runlog.INTERNAL_COLUMNS``): ``force/F_d1..2`` (N),
  ``switching/W_hat1..2`` (N), ``friction/f_hat1..2`` beside ``friction/true1..2`` (N, a
  simulator's truth), ``sliding/s1..2`` (mm/s), and ``arm/true_tip`` with
  ``error/true_tip_mm`` (a simulator's tip); any other extra column under ``extra/NAME``;
* the tip load a console switched during the run (the sidecar's ``switched_load_at_start`` and
  ``load_changes``): an event at each switch on ``events/load`` (a text log) and the load in
  force over the run, ``load/grams`` (a step at each switch).

* the declared model's health (``control_core/residuals/health.py``): ``health/kinematic_mm`` (the norm of
  the kinematic residual) and ``health/force_N`` (of the force residual), each beside the band
  the sensors' stated noise alone gives (``health/kinematic_band_mm``, ``health/force_band_N``)
  where the run states it (the sidecar's ``sensor_noise``).

One blueprint (``VIEWS``) puts every entity in a view, for recorded and live runs alike.

The whole run goes in with ``send_columns`` (one call per entity), not row by row.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from control_core.kinematics import backbones
from control_core.residuals.health import Health, SensorNoise, assess

from app.records.runlog import RecordedRun
from app.records.shape_columns import split_shape

BACKBONE_POINTS = 16
CC_LABEL = "CC curve of q (the declared model)"
# where the plant is not the CC curve of q: what the drawn shape is
PLANT_LABEL = "the plant's own backbone (its disks and tip, not the CC curve)"
# (view name, the entity roots it shows); the arm is the 3-D view, every other a time series
VIEWS = (("arm", ("arm",)), ("tip error (mm)", ("error",)),
         ("tensions T and commands u (N)", ("tension", "command")), ("F_d (N)", ("force",)),
         ("switching term W_hat (N)", ("switching",)),
         ("friction: f_hat and the truth (N)", ("friction",)),
         ("sliding variable s (mm/s)", ("sliding",)), ("q (mm), dq (mm/s)", ("q", "dq")),
         ("tip load switched from a console (g)", ("load",)),
         ("model health: residuals and their noise bands", ("health",)),
         ("other columns", ("extra",)))
EVENTS = ("events", "events")  # (view name, entity root): the text log of the load switches
# an internal column's entity and the factor to its unit there
_INTERNAL_ENTITIES = {
    **{f"f_hat{k}": (f"friction/f_hat{k}", 1.0) for k in (1, 2)},
    **{f"true_friction{k}": (f"friction/true{k}", 1.0) for k in (1, 2)},
    **{f"W_hat{k}": (f"switching/W_hat{k}", 1.0) for k in (1, 2)},
    **{f"s{k}": (f"sliding/s{k}", 1e3) for k in (1, 2)},
    **{f"F_d{k}": (f"force/F_d{k}", 1.0) for k in (1, 2)},
}


def export_run(run: RecordedRun, path: Path) -> Path:
    """Write ``run`` to the Rerun file ``path`` (``.rrd``) with a default layout."""
    import rerun as rr

    recording = rr.RecordingStream("tdcr", recording_id=run.path.stem)
    recording.set_sinks(rr.FileSink(str(path)), default_blueprint=_blueprint())
    shape, extras = split_shape(run.extras, run.path)
    try:  # (any run log is exported, one without a header too: the label says less)
        plant = run.header.config.plant
    except ValueError:
        plant = None
    label = (PLANT_LABEL if not isinstance(plant, str)
             else f"{plant}: the plant's own backbone (its disks and tip, not the CC curve)")
    send_rows(recording, run.robot, run.t, run.q, run.tip, run.tip_desired, run.tensions,
              run.command, extras, run.dq, shape=shape, shape_label=label)
    send_load_switches(recording, run.sidecar)
    send_health(recording, assess(run.robot, run.t, run.q, run.tensions, run.tip,
                                  stated_noise(run.sidecar)))
    recording.flush()
    recording.disconnect()
    return path


def send_rows(recording, robot, t: np.ndarray, q: np.ndarray, tip: np.ndarray,
              desired: np.ndarray, tensions: np.ndarray, command: np.ndarray,
              extras: dict[str, np.ndarray] | None = None, dq: np.ndarray | None = None, *,
              shape: np.ndarray | None = None, shape_label: str = PLANT_LABEL) -> None:
    """Rows of a run (NaN where a value is missing) as columns, one ``send_columns`` per
    entity. ``shape`` (rows, points, 3; NaN in rows without one): the plant's own backbone,
    drawn instead of the CC curve of q."""
    import rerun as rr

    nanoseconds = np.round(t * 1e9).astype(np.int64).astype("timedelta64[ns]")

    def send(entity, rows, archetype_columns):  # rows: the log rows the columns belong to
        recording.send_columns(entity, indexes=[rr.TimeColumn("time", duration=nanoseconds[rows])],
                               columns=archetype_columns)

    drawn = (np.zeros(len(t), dtype=bool) if shape is None
             else np.all(np.isfinite(shape), axis=(1, 2)))
    if drawn.any():  # the plant's own arm; a row between two kept shapes keeps the last one's
        strips = shape[drawn]
        send("arm/plant_backbone", drawn,
             rr.LineStrips3D.columns(strips=list(strips), labels=[shape_label] * len(strips)))
        # (rows before the first shape: the first one's)
        last = np.maximum.accumulate(np.where(drawn, np.arange(len(t)), np.argmax(drawn)))
        height = shape[last, -1, 2]
    else:
        strips = backbones(robot, q, BACKBONE_POINTS)
        height = strips[:, -1, 2]
        send("arm/backbone", np.ones(len(t), dtype=bool),
             rr.LineStrips3D.columns(strips=list(strips), labels=[CC_LABEL] * len(strips)))
    extras = dict(extras or {})
    nan = np.full(len(t), np.nan)
    true_tip = np.column_stack([extras.pop("true_x", nan), extras.pop("true_y", nan)])
    for name, points in (("arm/tip", tip), ("arm/desired", desired), ("arm/true_tip", true_tip)):
        seen = np.all(np.isfinite(points), axis=1)
        if seen.any():
            positions = np.column_stack([points[seen], height[seen]])
            send(name, seen, rr.Points3D.columns(positions=positions))
    for name, points in (("error/tip_mm", tip), ("error/true_tip_mm", true_tip)):
        both = np.all(np.isfinite(points), axis=1) & np.all(np.isfinite(desired), axis=1)
        if both.any():
            error = np.linalg.norm(points[both] - desired[both], axis=1) * 1e3
            send(name, both, rr.Scalars.columns(scalars=error))
    scalars = {f"q/{i + 1}": q[:, i] * 1e3 for i in range(2)}
    if dq is not None:
        scalars.update({f"dq/{i + 1}": dq[:, i] * 1e3 for i in range(2)})
    scalars.update({f"tension/T{i + 1}": tensions[:, i] for i in range(4)})
    scalars.update({f"command/u{i + 1}": command[:, i] for i in range(4)})
    for name, values in extras.items():
        entity, factor = _INTERNAL_ENTITIES.get(name, (f"extra/{name}", 1.0))
        scalars[entity] = values * factor
    for entity, values in scalars.items():
        finite = np.isfinite(values)
        if finite.any():
            send(entity, finite, rr.Scalars.columns(scalars=values[finite]))


def stated_noise(sidecar: dict) -> SensorNoise | None:
    """The sensors' stated noise a live core's run log keeps (``sensor_noise``), or None."""
    noise = sidecar.get("sensor_noise")
    if not (isinstance(noise, list) and len(noise) == 2
            and all(isinstance(v, (int, float)) for v in noise)):
        return None
    return SensorNoise(tracker=float(noise[0]), tension=float(noise[1]))


def send_health(recording, health: Health, after: float = -np.inf) -> None:
    """The health's residual series (their rows after ``after`` s) and their noise bands."""
    import rerun as rr

    for name, channel, scale in (("kinematic", health.kinematic, 1e3),
                                 ("force", health.force, 1.0)):
        if channel is None:
            continue
        unit = "mm" if name == "kinematic" else "N"
        rows = channel.t > after
        if not rows.any():
            continue
        nanoseconds = (np.round(channel.t[rows] * 1e9).astype(np.int64)
                       .astype("timedelta64[ns]"))
        index = [rr.TimeColumn("time", duration=nanoseconds)]
        recording.send_columns(f"health/{name}_{unit}", indexes=index,
                               columns=rr.Scalars.columns(scalars=channel.norm[rows] * scale))
        if channel.band is not None:
            recording.send_columns(f"health/{name}_band_{unit}", indexes=index,
                                   columns=rr.Scalars.columns(
                                       scalars=np.full(rows.sum(), channel.band * scale)))


def send_load_switches(recording, sidecar: dict) -> None:
    """The tip load switches of a run's sidecar, on the timeline: a text event at each (and at
    the start where a load was on already) on ``events/load``, and ``load/grams``, the load in
    force, stepping at each. A run with no switch and no load at its start has neither."""
    import rerun as rr

    at_start = sidecar.get("switched_load_at_start")
    changes = [c for c in sidecar.get("load_changes") or () if isinstance(c, dict)]
    if at_start is None and not changes:
        return
    times, grams, texts = [0.0], [0.0 if at_start is None else float(at_start["grams"])], []
    if at_start is not None:
        texts.append(f"tip load {at_start['grams']:g} g ({at_start['mode']}) on from the start")
    for change in changes:
        times.append(float(change["t"]))
        grams.append(float(change["grams"]))
        texts.append(f"tip load {change['grams']:g} g ({change['mode']}) on" if change["grams"]
                     else "tip load off")
    nanoseconds = np.round(np.array(times) * 1e9).astype(np.int64).astype("timedelta64[ns]")
    recording.send_columns("load/grams", indexes=[rr.TimeColumn("time", duration=nanoseconds)],
                           columns=rr.Scalars.columns(scalars=np.array(grams)))
    event_times = nanoseconds if at_start is not None else nanoseconds[1:]
    recording.send_columns("events/load",
                           indexes=[rr.TimeColumn("time", duration=event_times)],
                           columns=rr.TextLog.columns(text=texts, level=["INFO"] * len(texts)))


def _blueprint():
    import rerun.blueprint as rrb

    (arm_name, _), *series = VIEWS
    plots = [rrb.TimeSeriesView(name=name, origin="/",
                                contents=[f"+ /{root}/**" for root in roots])
             for name, roots in series]
    events_name, events_root = EVENTS
    return rrb.Blueprint(rrb.Horizontal(
        rrb.Vertical(rrb.Spatial3DView(origin="arm", name=arm_name),
                     rrb.TextLogView(origin=events_root, name=events_name),
                     row_shares=[4, 1]),
        rrb.Grid(*plots), column_shares=[2, 3]))


class LiveStream:
    """The console's states, live, to a Rerun viewer: served by gRPC on 127.0.0.1:``port``
    (``rerun --connect rerun+http://127.0.0.1:PORT/proxy``), the entities of
    :func:`export_run`. :meth:`add` only queues a state (it runs on the bus thread);
    :meth:`flush` sends the queued rows as columns, at most every ``period`` s (a column send
    costs about the same for 1 row as for 15, so the rows are batched)."""

    def __init__(self, robot, port: int | None, period: float = 0.25, *, sink=None) -> None:
        """``sink``: another Rerun sink instead of the gRPC server (``port`` None), e.g. an
        ``rr.FileSink`` to keep the live stream as a file."""
        import rerun as rr

        self.robot, self.period, self._last = robot, period, 0.0
        if sink is None:
            _check_port_free(port)  # the gRPC sink only logs a busy port; say it here
            sink = rr.GrpcServerSink(bind_ip="127.0.0.1", port=port)
        self.recording = rr.RecordingStream("tdcr")
        self.recording.set_sinks(sink, default_blueprint=_blueprint())
        self.url = None if port is None else f"rerun+http://127.0.0.1:{port}/proxy"
        self._rows: list = []
        self._health_sent = -np.inf  # s: the newest health row sent
        self._lock = threading.Lock()

    def add(self, state) -> None:
        with self._lock:
            self._rows.append(state)

    def flush(self, *, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.period:
            return
        self._last = now
        with self._lock:
            rows, self._rows = self._rows, []
        if not rows:
            return
        nan2 = (np.nan, np.nan)
        truth = np.array([r.true_friction if r.true_friction is not None else nan2
                          for r in rows])
        internals = {"true_friction1": truth[:, 0], "true_friction2": truth[:, 1]}
        for field, name in (("f_hat", "f_hat"), ("switching", "W_hat"), ("s", "s"),
                            ("force", "F_d")):
            values = np.array([getattr(r, field) for r in rows])
            internals.update({f"{name}{k + 1}": values[:, k] for k in range(2)})
        # the plant's own backbone (a state's disk frames' positions) where the states carry it
        shape = None
        if any(r.backbone is not None for r in rows):
            points = max(len(r.backbone) for r in rows if r.backbone is not None)
            shape = np.full((len(rows), points, 3), np.nan)
            for k, r in enumerate(rows):
                if r.backbone is not None and len(r.backbone) == points:
                    shape[k] = np.array(r.backbone)[:, :3]
        send_rows(self.recording, self.robot, np.array([r.t for r in rows]),
                  np.array([r.q for r in rows]),
                  np.array([r.tip if r.tip is not None else nan2 for r in rows]),
                  np.array([r.tip_desired if r.tip_desired is not None else nan2 for r in rows]),
                  np.array([r.tensions for r in rows]), np.array([r.command for r in rows]),
                  internals, np.array([r.dq for r in rows]), shape=shape)

    def add_health(self, health: Health) -> None:
        """The console's model health (its thread's): the rows newer than those sent."""
        newest = max((c.t[-1] for c in (health.kinematic, health.force)
                      if c is not None and len(c.t)), default=None)
        if newest is None:
            return
        with self._lock:
            after, self._health_sent = self._health_sent, max(self._health_sent, newest)
        send_health(self.recording, health, after)

    def close(self) -> None:
        self.flush(force=True)
        self.recording.flush()
        self.recording.disconnect()


def _check_port_free(port: int) -> None:
    import socket

    with socket.socket() as probe:
        try:
            probe.bind(("127.0.0.1", port))
        except OSError as error:
            raise OSError(f"Rerun stream: port {port} on 127.0.0.1 is not free ({error})") from None
