"""The simulated surgeon's hands: forces on chosen links following a time profile.

Forces enter through ``data.xfrc_applied`` (a wrench at the body's centre of mass), computed from a
force [N] applied at a point fixed on the link. This is ground truth about the world: the
admittance controller only sees it through the joint torque sensors.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np


class ProfileError(ValueError):
    """A malformed push profile (message names the field)."""


@dataclass(frozen=True)
class Push:
    """One hand: ``force_world_n`` [N] at ``point_link_m`` (in the link frame) on ``link``, from
    ``start_s`` for ``duration_s``, ramped in and out over ``ramp_s`` (hands do not jump)."""

    link: str
    start_s: float
    duration_s: float
    force_world_n: tuple[float, float, float]
    point_link_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ramp_s: float = 0.2

    def magnitude(self, t_s: float) -> float:
        """Envelope in [0, 1] at time t."""
        t0, t1 = self.start_s, self.start_s + self.duration_s
        if t_s <= t0 or t_s >= t1:
            return 0.0
        r = max(self.ramp_s, 1e-9)
        return min(1.0, (t_s - t0) / r, (t1 - t_s) / r)


@dataclass(frozen=True)
class PushProfile:
    name: str
    pushes: tuple[Push, ...]

    @property
    def end_s(self) -> float:
        return max((p.start_s + p.duration_s for p in self.pushes), default=0.0)

    @classmethod
    def from_dict(cls, d: dict, source: str = "profile") -> PushProfile:
        if not isinstance(d, dict) or not isinstance(d.get("pushes"), list):
            raise ProfileError(f"{source}: field 'pushes' must be a list of pushes")
        pushes = []
        for i, p in enumerate(d["pushes"]):
            where = f"{source}: pushes[{i}]"
            if not isinstance(p, dict):
                raise ProfileError(f"{where} must be an object")
            unknown = set(p) - {"link", "start_s", "duration_s", "force_world_n",
                                "point_link_m", "ramp_s"}
            if unknown:
                raise ProfileError(f"{where}: unknown field '{sorted(unknown)[0]}'")
            try:
                link = p["link"]
                if not isinstance(link, str):
                    raise ProfileError(f"{where}.link must be a string")
                vals = {}
                for k in ("start_s", "duration_s", "ramp_s"):
                    if k in p:
                        v = p[k]
                        if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                            raise ProfileError(
                                f"{where}.{k} must be a finite number >= 0, got {v!r}")
                        vals[k] = float(v)
                for k in ("force_world_n", "point_link_m"):
                    if k in p:
                        v = p[k]
                        if (not isinstance(v, list) or len(v) != 3
                                or not all(isinstance(x, (int, float)) and math.isfinite(x)
                                           for x in v)):
                            raise ProfileError(f"{where}.{k} must be 3 finite numbers, got {v!r}")
                        vals[k] = tuple(float(x) for x in v)
                pushes.append(Push(link=link, start_s=vals["start_s"],
                                   duration_s=vals["duration_s"],
                                   force_world_n=vals["force_world_n"],
                                   point_link_m=vals.get("point_link_m", (0.0, 0.0, 0.0)),
                                   ramp_s=vals.get("ramp_s", 0.2)))
            except KeyError as err:
                raise ProfileError(f"{where}: missing field '{err.args[0]}'") from None
        return cls(str(d.get("name", source)), tuple(pushes))

    @classmethod
    def load(cls, path: Path) -> PushProfile:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError:
            raise ProfileError(f"push profile not found: {path}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise ProfileError(f"push profile {path} is not valid JSON: {err}") from None
        return cls.from_dict(d, source=str(path))


class SurgeonHands:
    """Agent applying a :class:`PushProfile` to links of the composed model.

    Link names are those of the arm file (``link4``), resolved in the iiwa's namespace.
    """

    def __init__(self, sim, profile: PushProfile, prefix: str = "iiwa14") -> None:
        m = sim.model
        self.profile = profile
        self._bodies = []
        allowed = [f"link{i}" for i in range(1, 8)]
        for p in profile.pushes:
            bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{prefix}/{p.link}")
            if bid < 0 or p.link not in allowed:
                raise ProfileError(
                    f"unknown link '{p.link}' in push profile; allowed: {', '.join(allowed)}")
            self._bodies.append(bid)
        self.current_wrenches: list[tuple[int, np.ndarray, np.ndarray]] = []

    def apply(self, sim) -> None:
        d = sim.data
        t = sim.time_s
        for bid in set(self._bodies):
            d.xfrc_applied[bid] = 0.0
        self.current_wrenches = []
        for p, bid in zip(self.profile.pushes, self._bodies, strict=True):
            s = p.magnitude(t)
            if s == 0.0:
                continue
            f = s * np.asarray(p.force_world_n)
            point = d.xpos[bid] + d.xmat[bid].reshape(3, 3) @ np.asarray(p.point_link_m)
            torque = np.cross(point - d.xipos[bid], f)
            d.xfrc_applied[bid, :3] += f
            d.xfrc_applied[bid, 3:] += torque
            self.current_wrenches.append((bid, point, f))
