"""Playback of a recorded episode in viser with a timeline slider
(``tactar preview recordings/EPISODE.mcap``)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from tactar.geometry import Transform
from tactar.preview._scene import ArmView, base_scene
from tactar.preview._twin import TwinView, frame_camera, sim_twin_for
from tactar.record import Episode, load_episode
from tactar.tactile import MarkerFrame


class Playback:
    """An episode bound to a viser server; :meth:`show` draws the state at one time.

    Args:
        episode: a decoded episode (with images).
        server: a ``viser.ViserServer``.
        rate_hz: timeline resolution of the slider.
    """

    def __init__(self, episode: Episode, server: Any, *, rate_hz: float = 30.0) -> None:
        from tactar.schema import nearest_index, timeline_ns
        from tactar.tactile import load_profile

        self.episode = episode
        self.server = server
        self._nearest = nearest_index
        t0, t1 = episode.time_range_ns()
        self.times_ns = timeline_ns(t0, t1, rate_hz)
        base_scene(server)
        # a simulated episode: its scene rebuilt (task, seed) and posed from the recording
        self.kinematics = (sim_twin_for(episode.metadata, sorted(episode.arms))
                           if episode.joints else None)
        self.twin = TwinView(server, self.kinematics.scene) if self.kinematics else None
        self.arms = {
            name: ArmView(server, name, gripper=self.twin is None) for name in sorted(episode.arms)
        }
        for name, tr in episode.arms.items():
            self.arms[name].set_trail(tr.position_m[:: max(1, len(tr.position_m) // 2000)])
        self._framed = False
        self.profiles: dict[str, Any] = {}
        sensors = episode.metadata.get("sensors", {})
        for s in episode.markers:
            info = sensors.get(s, {}) if isinstance(sensors, dict) else {}
            try:
                self.profiles[s] = (load_profile(info.get("profile", s)), info.get("arm", "main"))
            except Exception:  # unknown profile: markers are shown without arrows
                continue
        gui = server.gui
        self.slider = gui.add_slider(
            "time (s)",
            min=0.0,
            max=max(self.duration_s, 1e-3),
            step=1.0 / rate_hz,
            initial_value=0.0,
        )
        self.play = gui.add_checkbox("play", initial_value=False)
        self.info = gui.add_markdown(self._title())
        self.images = {}
        for cam, track in {**episode.cameras, **episode.tactile_images}.items():
            if len(track):
                self.images[cam] = gui.add_image(track.decode(0), label=cam)
        self.shown_index = -1
        self.slider.on_update(lambda _: self.show_time(float(self.slider.value)))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def duration_s(self) -> float:
        return float(self.times_ns[-1] - self.times_ns[0]) * 1e-9 if len(self.times_ns) else 0.0

    def _title(self) -> str:
        e = self.episode
        return f"**{e.path.name}**  \ntask {e.task}, label {e.label}, {e.duration_s:.1f} s"

    def show_time(self, t_s: float) -> int:
        k = int(
            np.clip(
                round(t_s / max(self.duration_s, 1e-9) * (len(self.times_ns) - 1)),
                0,
                len(self.times_ns) - 1,
            )
        )
        return self.show(k)

    def show(self, k: int) -> int:
        """Draw timeline step ``k``; returns it."""
        t = self.times_ns[k : k + 1]
        ep = self.episode
        for name, tr in ep.arms.items():
            i = int(self._nearest(tr.time_ns, t)[0])
            view = self.arms[name]
            view.set_tcp(Transform(position=tr.position_m[i], quat_wxyz=tr.quat_wxyz[i]))
            view.set_wrench(tr.wrench_tcp[i])
            cmd = ep.commands.get(name)
            if cmd is not None and len(cmd.time_ns):
                ok = ~np.isnan(cmd.position_m[:, 0])
                if ok.any():
                    j = int(self._nearest(cmd.time_ns[ok], t)[0])
                    idx = np.flatnonzero(ok)[j]
                    view.set_target(
                        Transform(position=cmd.position_m[idx], quat_wxyz=cmd.quat_wxyz[idx])
                    )
        if self.twin is not None and self.kinematics is not None:
            joints = {}
            for arm, jt in ep.joints.items():
                i = int(self._nearest(jt.time_ns, t)[0])
                joints[arm] = (jt.names, jt.position[i])
            objects = {}
            for name, ot in ep.objects.items():
                if len(ot.time_ns):
                    i = int(self._nearest(ot.time_ns, t)[0])
                    objects[name] = Transform(position=ot.position_m[i], quat_wxyz=ot.quat_wxyz[i])
            self.twin.set_poses(self.kinematics.pose(joints, objects, int(t[0])))
        if not self._framed:  # open framed on the robot and the task
            self._framed = True
            if self.twin is not None:
                self.twin.frame_camera()
            else:
                tcps = [tr.position_m for tr in ep.arms.values() if len(tr.position_m)]
                if tcps:
                    frame_camera(self.server, np.concatenate(tcps))
        for sensor, (profile, arm) in self.profiles.items():
            from tactar.tactile.field import marker_arrows

            mk = ep.markers[sensor]
            i = int(self._nearest(mk.time_ns, t)[0])
            frame = MarkerFrame(
                int(mk.time_ns[i]),
                int(mk.index[i]),
                mk.reference_px,
                mk.flow_px[i].astype(np.float64),
                mk.valid[i],
                mk.inferred[i],
                bool(mk.frame_valid[i]),
                mk.image_size,
            )
            field = marker_arrows(profile, frame)
            if arm in self.arms:
                self.arms[arm].set_arrows(sensor, field.start_tcp, field.end_tcp, field.heat)
        for cam, handle in self.images.items():
            track = ep.cameras.get(cam) or ep.tactile_images[cam]
            handle.image = track.decode(int(self._nearest(track.time_ns, t)[0]))
        self.shown_index = k
        return k

    def run(self) -> None:
        """Block, advancing the slider while "play" is ticked (Ctrl-C to quit)."""
        period = 1.0 / 30.0
        while not self._stop.is_set():
            if self.play.value:
                nxt = float(self.slider.value) + period
                self.slider.value = 0.0 if nxt > self.duration_s else nxt
            time.sleep(period)

    def stop(self) -> None:
        self._stop.set()


def play_episode(path: str | Path, *, port: int = 8080, block: bool = True) -> Playback:
    """Open ``path`` in a viser server on ``port``; with ``block`` serve until Ctrl-C."""
    import viser

    episode = load_episode(path, images=True, tactile_images=True)
    server = viser.ViserServer(port=port)
    pb = Playback(episode, server)
    pb.show(0)
    if block:
        print(f"preview of {Path(path).name} at http://localhost:{port} (Ctrl-C to stop)")
        try:
            pb.run()
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
    return pb
