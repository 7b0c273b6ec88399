"""A game as a rerun recording: what the robot saw, what it chose, what it felt, what happened.

:class:`GameRecorder` is a :class:`jenga_play.game.Game` observer. On the simulated-time line
``sim`` it logs

- ``world/...`` — the tower, the arm and the turntable in 3D, every few control ticks;
- ``camera/view<k>/image`` — each perception look's camera frame, with the blocks the
  pipeline detected drawn on it (``.../blocks``, labelled by tower slot);
- ``overhead/image`` — the motion monitor's last frame of each pull, with its flow tracks
  (``overhead/image/tracks``: from where each feature was to where it is);
- ``force/measured_N``, ``force/mu_N_N``, ``force/threshold_N`` — the wrist sensor's pull
  force, ``mu (N_above + N_below)`` from the world's contacts, the abort threshold;
- ``side/image`` — the drag watch's last frame of each pull it watched, with its tracks
  (:mod:`jenga_play.drag_watch`: the levels beside the pulled block, from the side);
- ``motion/top_mm``, ``motion/drag_mm`` — the tower motion the monitor measured during each
  pull, and the drag of the levels beside it;
- ``planner`` — a text log of every look, choice (and why), outcome and the game's end.

Open the file with ``rerun FILE.rrd``.
"""

from __future__ import annotations

import numpy as np

from jenga_play.world_recording import WorldRecorder, open_recording

__all__ = ["GameRecorder"]


class GameRecorder:
    """Records a game to ``path`` (a ``.rrd`` file); pass it as the game's observer."""

    def __init__(self, path: str, *, every: int = 12) -> None:
        import rerun as rr

        self.rr = rr
        self.path = path
        self.every = every
        self.rec = open_recording("robot-jenga-game", path)
        self.robot = None
        self.world: WorldRecorder | None = None

    # ------------------------------------------------------------------ helpers
    def _now(self) -> None:
        if self.robot is not None:
            self.rec.set_time("sim", duration=float(self.robot.world.time_s))

    def _text(self, message: str, level: str = "INFO") -> None:
        self._now()
        self.rec.log("planner", self.rr.TextLog(message, level=level))

    # ------------------------------------------------------------------ observer calls
    def attach(self, robot) -> None:
        """Start recording ``robot``'s world."""
        self.robot = robot
        self.world = WorldRecorder(robot, self.rec, every=self.every)

    def perceived(self, perception) -> None:
        """Log a look: the camera frames and the detected blocks."""
        rr = self.rr
        self._now()
        for k, view in enumerate(getattr(perception, "frames", [])):
            image = np.asarray(view.image)
            self.rec.log(f"camera/view{k}/image", rr.Image(image[:, :, ::-1]))
            strips, labels = [], []
            for b in view.tower_blocks():  # the pipeline's blocks under their tower names
                quad = np.asarray(b["corners_px"], dtype=float)
                if quad.shape[0] >= 3:
                    strips.append(np.vstack([quad, quad[:1]]))
                    labels.append(b["name"])
            self.rec.log(
                f"camera/view{k}/image/blocks",
                rr.LineStrips2D(strips, labels=labels, colors=[[40, 220, 90]] * len(strips)),
            )
        wrong = getattr(perception, "cell_errors", None)
        self._text(
            f"looked at the tower: {getattr(perception, 'levels', '?')} levels, "
            f"{sum(map(sum, perception.occupancy))} blocks seen"
            + ("" if wrong is None else f" ({wrong} cells wrong against the truth)")
        )

    def choice(self, choice, view) -> None:
        """Log the planner's choice."""
        limits = []
        if np.isfinite(choice.max_force_N):
            limits.append(f"abort above {choice.max_force_N:.3f} N")
        if np.isfinite(choice.max_motion_mm):
            limits.append(f"or {choice.max_motion_mm:.2f} mm of tower motion")
        if np.isfinite(getattr(choice, "max_drag_mm", np.inf)):
            limits.append(f"or {choice.max_drag_mm:.2f} mm of drag beside it")
        self._text(f"try {choice.name}: {choice.why}; {' '.join(limits)}")
        if np.isfinite(choice.max_force_N):
            self.rec.log("force/threshold_N", self.rr.Scalars(float(choice.max_force_N)))

    def _log_watch(self, watch, image_path: str, series_path: str) -> None:
        """A watch's readings over the pull and its last frame with the flow tracks."""
        rr = self.rr
        for t, m in watch.series:
            if m is not None:
                self.rec.set_time("sim", duration=float(t))
                self.rec.log(series_path, rr.Scalars(float(m)))
        last = getattr(watch, "last", None)
        image = getattr(watch, "last_image", None)
        if image is not None and last is not None:
            self._now()
            self.rec.log(image_path, rr.Image(np.asarray(image)[:, :, ::-1]))
            ref, now = np.asarray(last.reference_xy), np.asarray(last.points_xy)
            if len(ref) and len(ref) == len(now):
                self.rec.log(
                    f"{image_path}/tracks",
                    rr.LineStrips2D(
                        [np.vstack([a, b]) for a, b in zip(ref, now, strict=True)],
                        colors=[[250, 200, 40]] * len(ref),
                    ),
                )

    def attempt(self, record: dict, result, watch, drag=None) -> None:
        """Log an attempt: forces over time, the watches' views and the outcome."""
        if self.world is not None:
            self.world.log_forces(result)
        if watch is not None:
            self._log_watch(watch, "overhead/image", "motion/top_mm")
        if drag is not None:
            self._log_watch(drag, "side/image", "motion/drag_mm")
        level = "WARN" if record.get("collapsed") else "INFO"
        self._text(
            f"{record['block']}: {record['outcome']} ({record.get('reason', '')}); peak "
            f"{record.get('peak_force_N') or 0:.3f} N, tower moved "
            f"{record.get('movement_mm') or 0:.2f} mm",
            level,
        )

    def finish(self, trial) -> None:
        """Log the end of the game and write the file."""
        self._text(
            f"game over: {trial.end_reason}; {trial.extracted} out, {trial.placed} on top, "
            f"{trial.attempts} attempts, tower {trial.final_levels} levels"
        )
        if self.world is not None:
            self.world.log_scene()
            if self.world in self.robot.observers:
                self.robot.observers.remove(self.world)
        self.rec.flush()
