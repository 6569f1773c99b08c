"""The console's "Model" tab: the declared model's live health, "Analyse run" and "Use corrected
model" (closing the loop in the operator's hands).

* **Model health**: every ``HEALTH_PERIOD`` s, on a thread of its own (never the bus's, never
  the core's loop), the last ``HEALTH_WINDOW_S`` s of states through
  ``control_core.residuals.health``: the kinematic and force residuals against the bands the
  core's stated sensor noise gives (``Status.sensor_noise``), a one-line verdict, two plots;
  and to Rerun where the console streams there.
* **Analyse run**: a recorded run (the list of the record folder, newest first) analysed by
  ``app.console.analysis.AnalysisJob`` (``tdcr residual`` in a process of its own):
  its progress, then its summary, the effects with their parameters, before and after on
  held-out data, whether the answer is complete, and its figure.
* **Use corrected model**: after a confirmation, the analysis's ``model.toml`` goes to the core
  as a ``UseModel`` (the core checks it and uses it for the next run, or says why not: a replay
  refuses it); "Declared model" goes back. The tab says which model is in force and each run's
  tracking error beside the run before's.
"""

from __future__ import annotations

import dataclasses
import re
import threading
import time
from pathlib import Path

import numpy as np

from control_core import load_robot
from control_core.residuals.health import SensorNoise, assess

from app.console.analysis import AnalysisJob, recorded_runs
from app.console.history import History
from app.wire.messages import Mode, State, Status, UseModel

HEALTH_PERIOD = 2.0  # s between two assessments (the verdict "updates every few seconds")
HEALTH_WINDOW_S = 10.0  # s of states assessed
HEALTH_ROWS = int(60.0 * 1000)  # a minute of states at up to 1 kHz
# the health history's columns: t, q1, q2, T1..T4, x, y
T, Q, TENSIONS, TIP = 0, slice(1, 3), slice(3, 7), slice(7, 9)
REPORT_LINES = 40  # of report.md shown in the page


class ModelPanel:
    """Built by ``Console`` inside its insides' panel; ``add_state`` / ``add_status`` on the
    bus's thread (cheap: a row's copy); ``close`` by the console's."""

    def __init__(self, console, tab, record: Path) -> None:
        self.console, self.record = console, Path(record)
        self._lock = threading.Lock()
        self._rows = History(HEALTH_ROWS, 9)
        self._status: Status | None = None
        self._job: AnalysisJob | None = None
        self._shown_job: tuple | None = None  # what of the job the page shows now
        self._runs: list[tuple[str, str, float]] = []  # (run log, model, tracking RMSE mm)
        self._squares: list[float] = []  # the run under way's squared tracking errors
        self._recording = ""
        self._model = ""  # the model in force when the run under way began
        self._stop = threading.Event()
        self.tab = tab
        with tab:
            self._build()
        self._thread = threading.Thread(target=self._health_loop, name="console health",
                                        daemon=True)
        self._thread.start()

    # -- layout ------------------------------------------------------------------------------
    def _build(self) -> None:
        gui = self.console.server.gui
        self.verdict = gui.add_markdown("**model health**: waiting for states")
        plot = self.console._plot
        self.kinematic_plot = plot(_band_series("|e_p| (mm)"),
                                   "kinematic residual: tracked tip - model tip (mm)",
                                   (0.0, 0.5))
        self.force_plot = plot(_band_series("|r| (N)"),
                               "force residual: measured - model's Q (N)", (0.0, 0.2))
        with gui.add_folder("Analyse run"):
            self.run_choice = gui.add_dropdown("Run", ("(none yet)",))
            refresh = gui.add_button("Refresh the list")
            self.analyse = gui.add_button("Analyse run")
            self.analysis_text = gui.add_markdown("")
        with gui.add_folder("Model in force"):
            self.model_text = gui.add_markdown("the declared model")
            self.use = gui.add_button("Use corrected model", disabled=True)
            self.declared = gui.add_button("Declared model")
            self.runs_text = gui.add_markdown("")
        self.figure = None
        refresh.on_click(lambda _: self._refresh_runs())
        self.analyse.on_click(lambda _: self._start_analysis())
        self.use.on_click(lambda event: self._confirm(event.client))
        self.declared.on_click(lambda _: self.console.send(UseModel(name="")))
        self._refresh_runs()

    def _refresh_runs(self) -> None:
        runs = [p.name for p in recorded_runs(self.record)]
        self.run_choice.options = tuple(runs) or ("(none yet)",)
        if runs:
            self.run_choice.value = runs[0]

    # -- the bus's thread --------------------------------------------------------------------
    def add_state(self, state: State) -> None:
        tip = (np.nan, np.nan) if state.tip is None else state.tip
        with self._lock:
            self._rows.append((state.t, *state.q, *state.tensions, *tip))
            if state.mode == Mode.RUNNING and state.tip is not None and state.tip_desired:
                self._squares.append(float(np.sum(np.subtract(state.tip,
                                                              state.tip_desired) ** 2)))

    def add_status(self, status: Status) -> None:
        with self._lock:
            self._status = status
            if status.recording != self._recording:  # a run began or ended
                if self._recording and self._squares:
                    rmse = 1e3 * float(np.sqrt(np.mean(self._squares)))
                    self._runs.append((Path(self._recording).name, self._model or "declared",
                                       rmse))
                self._recording, self._squares = status.recording, []
                self._model = status.model

    # -- the health's thread -----------------------------------------------------------------
    def _health_loop(self) -> None:
        while not self._stop.wait(HEALTH_PERIOD):
            try:
                self._assess()
                self._show_analysis()
            except Exception as error:  # the page must keep updating: say it, go on
                self.verdict.content = f"**model health**: failed ({type(error).__name__}: " \
                                       f"{str(error)[:200]})"

    def _assess(self) -> None:
        with self._lock:
            rows = self._rows.window(HEALTH_WINDOW_S)
            status = self._status
        if rows is None or len(rows) < 2 or status is None:
            return
        noise = (None if status.sensor_noise is None
                 else SensorNoise(tracker=status.sensor_noise[0], tension=status.sensor_noise[1]))
        robot, unmodelled = _with_load(self.console.robot, status)
        health = assess(robot, rows[:, T], rows[:, Q], rows[:, TENSIONS], rows[:, TIP], noise)
        text = f"**model health** (last {HEALTH_WINDOW_S:g} s): {health.verdict}{unmodelled}"
        if self.verdict.content != text:
            self.verdict.content = text
        for plot, channel, scale in ((self.kinematic_plot, health.kinematic, 1e3),
                                     (self.force_plot, health.force, 1.0)):
            if channel is not None and len(channel.t) > 1:
                band = np.full(len(channel.t), np.nan if channel.band is None
                               else channel.band * scale)
                plot.data = (channel.t, channel.norm * scale,
                             np.nan_to_num(band, nan=0.0))
        if self.console.rerun is not None:
            self.console.rerun.add_health(health)
        self._show_model(status)

    def _show_model(self, status: Status) -> None:
        model = status.model or "the declared model"
        text = f"in force for the next run: **{model}**"
        if text != self.model_text.content:
            self.model_text.content = text
        with self._lock:
            runs = list(self._runs[-2:])
        if runs:
            said = " → ".join(f"{rmse:.2f} mm ({name}, {model})" for name, model, rmse in runs)
            text = f"tracking error (tracked tip, RMS): {said}"
            if text != self.runs_text.content:
                self.runs_text.content = text
        ready = (self._job is not None and self._shown_job is not None
                 and self._shown_job[1] is not None)
        mine = status.operator == self.console.id and status.mode in (Mode.IDLE, Mode.HOLD)
        self.use.disabled = not (ready and mine)

    # -- the analysis ------------------------------------------------------------------------
    def _start_analysis(self) -> None:
        name = self.run_choice.value
        if not re.fullmatch(r"[^/\\]+\.csv", name or "") or self._job_running():
            return
        run = self.record / name
        job = AnalysisJob(run, self.record / "analyses" / run.stem)
        job.start()
        self._job, self._shown_job = job, None
        self.analysis_text.content = f"analysing `{name}`..."

    def _job_running(self) -> bool:
        return self._job is not None and self._job.snapshot().running

    def _show_analysis(self) -> None:
        job = self._job
        if job is None:
            return
        snapshot = job.snapshot()
        if snapshot.running:
            self.analysis_text.content = f"analysing `{job.run.name}`: {snapshot.progress}"
            return
        if self._shown_job is not None and self._shown_job[0] is job:
            return
        if snapshot.error is not None:
            self._shown_job = (job, None)
            self.analysis_text.content = f"**analysis failed**: {snapshot.error}"
            return
        model = snapshot.out / "model.toml"
        self._shown_job = (job, model if model.exists() else None)
        self.analysis_text.content = _answer_markdown(snapshot.report, snapshot.out)
        self._show_figure(snapshot.out / "residual.png")

    def _show_figure(self, path: Path) -> None:
        if not path.exists():
            return
        import matplotlib.image

        image = (matplotlib.image.imread(str(path))[:, :, :3] * 255).astype(np.uint8)
        if self.figure is not None:
            self.figure.remove()
        with self.tab:
            self.figure = self.console.server.gui.add_image(image, label="residual figure")

    def _confirm(self, client) -> None:
        """Ask once, in the page that pressed it, before the next run uses the model."""
        model_path = None if self._shown_job is None else self._shown_job[1]
        if model_path is None or client is None:
            return
        corrected = load_robot(model_path)
        effects = corrected.effects.nonzero()
        with client.gui.add_modal("Use the corrected model?") as modal:
            client.gui.add_markdown(
                f"The next run's controller uses **{corrected.name}**: "
                + (", ".join(f"{k} {v:g}" for k, v in effects.items()) or "no effects")
                + f"; E {corrected.E:.4g} Pa. The core checks it; the declared model comes "
                  "back with \"Declared model\".")
            yes = client.gui.add_button("Use it")
            no = client.gui.add_button("Cancel")

            @yes.on_click
            def _(_event) -> None:
                self.console.send(UseModel(
                    name=corrected.name, E=corrected.E,
                    friction_mu=None if corrected.friction is None else corrected.friction.mu,
                    effects={k: float(v) for k, v in effects.items()}))
                modal.close()

            no.on_click(lambda _event: modal.close())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._job is not None:
            self._job.stop()


def _with_load(robot, status: Status):
    """The declared model with the tip load in force (an operator's switch is declared, as the
    run log records it), and what the verdict adds where the load cannot be modelled: a
    pulley's string pulls toward a point the status does not give."""
    load = status.load
    if load is None or load.grams <= 0.0:
        return robot, ""
    if load.mode != "constant":
        return robot, f" (a {load.grams:g} g {load.mode} load is on and not in the model)"
    effects = dataclasses.replace(robot.effects,
                                  tip_payload=robot.effects.tip_payload + load.grams * 1e-3)
    return robot.replace(effects=effects), ""


def _band_series(label: str) -> tuple[dict, ...]:
    return ({"label": "t (s)"}, {"label": label, "stroke": "purple"},
            {"label": "noise band", "stroke": "gray", "dash": [6, 4]})


def _answer_markdown(report: dict, out: Path) -> str:
    """The analysis's answer in the page: its report.md's summary, then the effects, the
    error before and after on held-out data, and whether it is complete."""
    try:
        summary = (out / "report.md").read_text().splitlines()[:REPORT_LINES]
    except OSError:
        summary = []
    # its words (the plain summary first), not its tables and figure links: report.md has them
    for k, line in enumerate(summary):
        if line.startswith(("|", "![")):
            summary = summary[:k] + [f"... the whole report: `{out / 'report.md'}`"]
            break
    # the report's headings a level under the tab's own text
    summary = [re.sub(r"^(#{1,3}) ", lambda m: "#" * (len(m.group(1)) + 3) + " ", line)
               for line in summary]
    effect = report.get("effect")
    parameters = report.get("parameters") or {}
    intervals = report.get("parameter_ci95") or {}
    said = ", ".join(_with_interval(k, v, intervals.get(k)) for k, v in parameters.items())
    lines = [f"**answer**: `{effect}`" + (f" ({said})" if parameters else "")]
    if parameters and not intervals:
        lines.append("(no interval: the effects' parameters come from their joint refit)")
    if "complete" in report:
        lines.append(f"complete: **{'yes' if report['complete'] else 'no'}**"
                     + ("" if report["complete"] else " (a structured remainder is left)"))
    for key in sorted(report.get("before") or {}):
        before, after = report["before"][key], (report.get("after") or {}).get(key)
        if isinstance(before, (int, float)) and isinstance(after, (int, float)):
            ci = (report.get("after_ci95") or {}).get(key)
            said = f" [{ci[0]:.4g}, {ci[1]:.4g}]" if ci and None not in ci else ""
            lines.append(f"{key}: {before:.4g} → {after:.4g}{said} (held-out)")
    return "  \n".join(lines) + "\n\n" + "\n".join(summary)


def _with_interval(name: str, value: float, interval) -> str:
    said = f"{name} {value:.4g}"
    if interval and None not in interval:
        said += f" [{interval[0]:.4g}, {interval[1]:.4g}] 95 %"
    return said
