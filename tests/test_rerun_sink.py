"""A recorded run as a Rerun recording (app.records.rerun_sink, `tdcr rerun`)."""

import re
from dataclasses import replace

import numpy as np
import pytest

from app.cli import main
from app.studies.experiments import run_log_columns
from app.loop.headless import run_closed_loop
from app.records.runlog import read_run, write_run
from control_core import load_controller, load_robot, load_trajectory, make_controller
from drivers.simulator import Simulator, load_plant

rerun_chunk = pytest.importorskip("rerun.chunk")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two seconds of AFSMC on the rig with a 20 Hz tracker: a third of the rows have a tip."""
    robot, params = load_robot("experiment"), load_controller("experiment")
    rig = load_plant("rig")
    plant = replace(rig, sensors=replace(rig.sensors, tracker_rate=20.0))
    log = run_closed_loop(robot, make_controller("AFSMC", robot, params),
                          load_trajectory("circle", robot), Simulator(robot, plant, rate=60.0),
                          duration=2.0)
    stem = tmp_path_factory.mktemp("runs") / "run"
    write_run(stem, {**robot.sidecar(), "name": robot.name}, run_log_columns(log))
    return stem.with_suffix(".csv")


def entity_rows(path):
    summary = rerun_chunk.RrdReader(str(path)).store().summary()
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(/\S+) rows=(\d+)", summary,
                                                             re.MULTILINE)}


def test_every_column_is_on_the_time_line_with_its_rows(recorded, tmp_path, capsys):
    out = tmp_path / "run.rrd"
    assert main(["rerun", str(recorded), "--out", str(out)]) == 0
    assert "open it with `rerun" in capsys.readouterr().out
    run, rows = read_run(recorded), entity_rows(out)
    n, seen = len(run), int(np.all(np.isfinite(run.tip), axis=1).sum())
    assert 0 < seen < n
    assert rows["/arm/backbone"] == rows["/arm/desired"] == n
    assert rows["/arm/tip"] == rows["/error/tip_mm"] == seen  # only where the tracker sampled
    for name in ("q/1", "q/2", "tension/T1", "tension/T4", "command/u1", "command/u4"):
        assert rows[f"/{name}"] == n
    assert rows["/friction/f_hat1"] == n and rows["/friction/true2"] == n


def test_a_recording_carries_the_model_health_and_its_bands_where_the_noise_is_stated(
        recorded, tmp_path):
    import json
    import shutil

    stated = tmp_path / "stated.csv"
    shutil.copyfile(recorded, stated)
    sidecar = json.loads(recorded.with_suffix(".json").read_text())
    sidecar["sensor_noise"] = [0.15e-3, 0.05]  # the rig plant's (a live core writes it)
    stated.with_suffix(".json").write_text(json.dumps(sidecar))
    for run_path, banded in ((recorded, False), (stated, True)):
        out = tmp_path / f"{run_path.stem}.rrd"
        assert main(["rerun", str(run_path), "--out", str(out)]) == 0
        rows, run = entity_rows(out), read_run(run_path)
        tracked = int(np.all(np.isfinite(run.tip), axis=1).sum())
        assert rows["/health/kinematic_mm"] == tracked and rows["/health/force_N"] > 0
        assert ("/health/kinematic_band_mm" in rows) == banded
        assert ("/health/force_band_N" in rows) == banded


def test_a_bad_run_is_refused_by_name(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q1\n0,0\n")
    assert main(["rerun", str(bad)]) == 2
    assert "bad" in capsys.readouterr().err


def test_a_live_stream_on_a_taken_port_is_refused_by_name():
    import socket

    from app.records.rerun_sink import LiveStream
    from control_core import load_robot

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OSError, match=f"Rerun stream: port {port} on 127.0.0.1 is not free"):
            LiveStream(load_robot("experiment"), port)


def test_every_entity_of_a_recording_is_in_a_view_and_rerun_verifies_it(recorded, tmp_path):
    """The .rrd of an experiment's run and of a live stream alike: every entity is shown by one
    view of the blueprint, and Rerun's own `rerun rrd verify` loads it."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from app.records.rerun_sink import _INTERNAL_ENTITIES, VIEWS
    from app.records.runlog import INTERNAL_COLUMNS

    assert set(_INTERNAL_ENTITIES) | {"true_x", "true_y"} == set(INTERNAL_COLUMNS)
    out = tmp_path / "run.rrd"
    assert main(["rerun", str(recorded), "--out", str(out)]) == 0
    roots = {root for _, view_roots in VIEWS for root in view_roots}
    entities = entity_rows(out)
    for entity in entities:  # (Rerun's own /__properties aside)
        assert entity.startswith("/__") or entity.split("/")[1] in roots, entity
    for name in ("/force/F_d1", "/switching/W_hat2", "/friction/f_hat1", "/friction/true1",
                 "/sliding/s2", "/dq/1", "/arm/true_tip", "/error/true_tip_mm"):
        assert entities[name] == len(read_run(recorded)), name
    assert not any(e.startswith("/extra/") for e in entities)  # every column has its place
    # the interpreter's own scripts first: the venv may be used without being activated
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    assert rerun is not None, "the rerun CLI comes with rerun-sdk"
    verified = subprocess.run([rerun, "rrd", "verify", str(out)], capture_output=True,
                              text=True, timeout=120)
    assert verified.returncode == 0, verified.stderr[-2000:]


def test_a_live_stream_sends_every_state_field(tmp_path):
    """LiveStream's rows as the console's states carry them, written to a file sink here."""
    import rerun as rr

    from app.wire.messages import Mode, State
    from app.records.rerun_sink import LiveStream

    out = tmp_path / "live.rrd"
    stream = LiveStream(load_robot("experiment"), None, period=0.0, sink=rr.FileSink(str(out)))
    for k in range(10):
        stream.add(State(seq=k, t=k / 60, mode=Mode.RUNNING, q=(-1e-3, 0.0), dq=(1e-3, 0.0),
                         tensions=(1.0, 0.0, 0.0, 0.0), command=(1.0, 0.0, 0.0, 0.0),
                         tip=(0.01, 0.0) if k % 3 == 0 else None, tip_desired=(0.01, 0.001),
                         f_hat=(0.1, 0.2), switching=(0.3, 0.4), s=(1e-3, 2e-3),
                         force=(-1.0, 0.0), true_friction=(0.05, 0.06)))
    stream.close()
    entities = entity_rows(out)
    for name in ("/force/F_d1", "/switching/W_hat1", "/friction/f_hat2", "/friction/true2",
                 "/sliding/s1", "/dq/2", "/tension/T1", "/command/u4", "/arm/desired"):
        assert entities[name] == 10, name
    assert entities["/arm/tip"] == 4


def entity_columns(path, entity):
    """The named entity's (temporal) chunks as {column: values}, in row order."""
    found: dict[str, list] = {}
    for chunk in rerun_chunk.RrdReader(str(path)).store().stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        for name in ("LineStrips3D:strips", "LineStrips3D:labels", "Points3D:positions"):
            if name in batch.schema.names:
                found.setdefault(name, []).extend(batch.column(name).to_pylist())
    return found


def first_strips(values):  # one strip per row: its points
    return [np.array(row[0]) for row in values]


@pytest.fixture(scope="module")
def mujoco_run(tmp_path_factory):
    """A short AFSMC-RA run on the MuJoCo plant, written as an experiment writes it."""
    pytest.importorskip("mujoco")
    from app.studies.experiments import RunSpec, execute

    result = execute(RunSpec(robot="experiment", plant="mujoco", controller="AFSMC-RA",
                             trajectory="circle", period=3.0, cycles=1))
    stem = tmp_path_factory.mktemp("mujoco") / "run"
    write_run(stem, result.sidecar, run_log_columns(result.log, result.shape))
    return stem.with_suffix(".csv"), result


def test_a_mujoco_run_draws_mujoco_s_shape_not_the_cc_curve(mujoco_run, tmp_path):
    """The run log keeps the plant's own backbone (old readers see extra columns), and the .rrd
    draws that - labelled as the plant's - instead of the CC curve of q, which sags less."""
    from control_core.kinematics import backbones

    from app.records.shape_columns import split_shape

    csv, result = mujoco_run
    run = read_run(csv)
    shape, rest = split_shape(run.extras, csv)
    assert shape.shape == (len(run), result.shape.shape[1], 3) and "true_x" in rest
    assert np.abs(shape - result.shape).max() <= 0.5e-7  # the 0.1 um rounding, no more
    out = tmp_path / "run.rrd"
    assert main(["rerun", str(csv), "--out", str(out)]) == 0
    rows = entity_rows(out)
    assert rows["/arm/plant_backbone"] == len(run) and "/arm/backbone" not in rows
    drawn = entity_columns(out, "/arm/plant_backbone")
    strips = first_strips(drawn["LineStrips3D:strips"])
    assert len(strips) == len(run) and strips[0].shape == shape.shape[1:]
    assert np.abs(np.array(strips) - shape).max() < 1e-6  # (float32 in Rerun)
    assert all(len(row) == 1 and "mujoco" in row[0] and "not the CC curve" in row[0]
               for row in drawn["LineStrips3D:labels"])  # (one label per row)
    # it is MuJoCo's arm, not the CC curve of the same q: the CC tip is millimetres off (sag)
    cc_tips = backbones(run.robot, run.q, 16)[:, -1, :]
    assert np.median(np.linalg.norm(np.array(strips)[:, -1, :] - cc_tips, axis=1)) > 1e-3
    # the tip points are drawn at MuJoCo's tip height
    tips = np.array(entity_columns(out, "/arm/true_tip")["Points3D:positions"])[:, 0, :]
    assert tips[:, 2] == pytest.approx(shape[:, -1, 2], abs=1e-6)


def test_a_run_without_a_shape_still_draws_the_cc_curve_labelled(recorded, tmp_path):
    out = tmp_path / "run.rrd"
    assert main(["rerun", str(recorded), "--out", str(out)]) == 0
    assert "/arm/plant_backbone" not in entity_rows(out)
    labels = entity_columns(out, "/arm/backbone")["LineStrips3D:labels"]
    assert len(labels) == len(read_run(recorded)) and set(map(tuple, labels)) == {
        ("CC curve of q (the declared model)",)}


def test_shape_columns_keep_at_most_60_rows_a_second_and_a_broken_set_is_refused():
    from app.records.shape_columns import SHAPE_RATE, shape_columns, split_shape

    for rate in (60.0, 1000.0):
        t = np.arange(int(2 * rate)) / rate
        shape = np.random.default_rng(0).normal(size=(len(t), 4, 3))
        columns = shape_columns(t, shape)
        kept = np.isfinite(columns["shape0_x"])
        assert kept[0] and kept.sum() == min(len(t), int(2 * SHAPE_RATE))
        back, _ = split_shape(columns, "here")
        assert np.allclose(back[kept], shape[kept], atol=1e-7) and np.all(np.isnan(back[~kept]))
    del columns["shape2_y"]
    with pytest.raises(ValueError, match="here: column shape2_y is missing"):
        split_shape(columns, "here")
    columns = shape_columns(np.arange(3) / 60.0, shape[:3])  # every row kept
    columns["shape1_z"] = columns["shape1_z"].copy()
    columns["shape1_z"][1] = np.nan
    with pytest.raises(ValueError, match="here: data row 2 has part of a shape"):
        split_shape(columns, "here")


def test_a_live_recorder_s_shape_rows_are_the_whole_log_s_columns():
    """``ShapeRows`` (the live core's, one row at a time) thins and rounds as ``shape_columns``
    (an experiment's, the whole log) does, at 60 Hz and at 1 kHz."""
    from app.records.shape_columns import ShapeRows, shape_columns

    for rate in (60.0, 1000.0):
        t = np.cumsum(np.full(int(3 * rate), 1.0 / rate)) - 1.0 / rate  # (a run clock's sums)
        shape = np.random.default_rng(1).normal(size=(len(t), 5, 3))
        whole = shape_columns(t, shape)
        rows = ShapeRows(5)
        live = np.array([rows.row(tk, np.c_[sk, np.ones((5, 4))]) for tk, sk in zip(t, shape)])
        assert rows.names == tuple(whole)
        np.testing.assert_array_equal(live, np.column_stack(list(whole.values())))


def test_a_live_stream_draws_the_state_s_own_backbone(tmp_path):
    import rerun as rr

    from app.wire.messages import Mode, State
    from app.records.rerun_sink import LiveStream

    out = tmp_path / "live.rrd"
    stream = LiveStream(load_robot("experiment"), None, period=0.0, sink=rr.FileSink(str(out)))
    poses = tuple((0.001 * k, -0.002 * k, 0.01 * k, 1.0, 0.0, 0.0, 0.0) for k in range(6))
    for k in range(5):
        stream.add(State(seq=k, t=k / 60, mode=Mode.RUNNING, q=(-1e-3, 0.0), backbone=poses,
                         tip_desired=(0.01, 0.001)))
    stream.close()
    rows = entity_rows(out)
    assert rows["/arm/plant_backbone"] == 5 and "/arm/backbone" not in rows
    strips = first_strips(entity_columns(out, "/arm/plant_backbone")["LineStrips3D:strips"])
    assert np.allclose(strips[-1], np.array(poses)[:, :3])
    desired = np.array(entity_columns(out, "/arm/desired")["Points3D:positions"])[:, 0, :]
    assert desired[:, 2] == pytest.approx(0.05)  # at the plant's tip height


def test_the_load_switches_of_a_run_are_events_on_its_timeline(recorded, tmp_path):
    """A run's tip-load switches (its sidecar's) are on the timeline: a text event at each, and
    the load in force stepping at each; both in a view of the blueprint."""
    import json

    from app.records.rerun_sink import EVENTS, VIEWS

    stem = tmp_path / "loaded"
    stem.with_suffix(".csv").write_text(recorded.read_text())
    sidecar = json.loads(recorded.with_suffix(".json").read_text())
    sidecar.update({"switched_load_at_start": {"grams": 50.0, "mode": "constant"},
                    "load_changes": [{"t": 0.5, "grams": 100.0, "mode": "pulley"},
                                     {"t": 1.25, "grams": 0.0, "mode": "constant"}]})
    stem.with_suffix(".json").write_text(json.dumps(sidecar))
    out = tmp_path / "loaded.rrd"
    assert main(["rerun", str(stem.with_suffix(".csv")), "--out", str(out)]) == 0
    rows = entity_rows(out)
    assert rows["/events/load"] == 3  # on from the start, switched, off
    assert rows["/load/grams"] == 3
    grams, texts = [], []
    for chunk in rerun_chunk.RrdReader(str(out)).store().stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/load/grams" and not chunk.is_static:
            grams += [v[0] for v in batch.column("Scalars:scalars").to_pylist()]
        if chunk.entity_path == "/events/load" and not chunk.is_static:
            texts += [v[0] for v in batch.column("TextLog:text").to_pylist()]
    assert grams == [50.0, 100.0, 0.0]
    assert texts[0] == "tip load 50 g (constant) on from the start"
    assert texts[1:] == ["tip load 100 g (pulley) on", "tip load off"]
    roots = {root for _, view_roots in VIEWS for root in view_roots}
    assert "load" in roots and EVENTS[1] == "events"
    plain = tmp_path / "plain.rrd"  # a run without a switch: no load entities at all
    assert main(["rerun", str(recorded), "--out", str(plain)]) == 0
    assert not {"/events/load", "/load/grams"} & set(entity_rows(plain))
