"""Robot and sensor specifications: the public figures, in SI units, as frozen dataclasses.

The MJCF files under ``assets/`` carry the same numbers for the physics; this module carries them
for the Python side, plus what MuJoCo cannot hold (joint speed limits, sensor modes and range).

Sources, cited per value below:
- [D5] /work/shared/DESIGN.md §5: ASUS Xtion PRO LIVE figures (the ASUS specification as restated
  there).
- [D6] /work/shared/DESIGN.md §6: KUKA LBR iiwa 14 R820 datasheet figures as restated there, and the
  KUKA LWR4+ link lengths and limits.
- [PUB] "KUKA LWR4+ public specification": torque and speed figures recalled from public material,
  NOT checked against a KUKA datasheet here.
- [MJCF] Chosen in the asset file named, where that file explains the choice.

Conventions: ``joint_limits_rad[i]`` is ``(low, high)`` of joint i; ``link_lengths_m`` is
``(base→joint2, joint2→joint4, joint4→joint6, joint6→flange)`` along the straight-up arm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"
"""Directory holding the MJCF assets."""

XTION_ASSET_PATH = ASSETS_DIR / "xtion" / "xtion.xml"
TABLE_ASSET_PATH = ASSETS_DIR / "table" / "table.xml"

FLANGE_SITE = "flange"
"""Site on each arm's flange face, +z out of the flange (where the camera is attached)."""
EE_SITE = "ee"
"""Site at the tip of the LWR4+ tool: the moving obstacle point."""
DEPTH_CAMERA = "depth"
"""Name of the depth camera in assets/xtion/xtion.xml."""
BONE_MOUNT_SITE = "bone_mount"
"""Site at the centre of the table's top surface."""

_JOINT_NAMES = tuple(f"joint{i}" for i in range(1, 8))


def _rad(values_deg: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(math.radians(v) for v in values_deg)


def _symmetric_limits_rad(limits_deg: tuple[float, ...]) -> tuple[tuple[float, float], ...]:
    return tuple((-math.radians(v), math.radians(v)) for v in limits_deg)


@dataclass(frozen=True)
class ArmSpec:
    """A 7-DOF arm: names, kinematic figures, limits and the MJCF that models it.

    Attributes:
        name: model name, also the dm_control namespace (``iiwa14/joint1``).
        joint_names: joint names in the MJCF, base to flange.
        link_lengths_m: (base→joint2, joint2→joint4, joint4→joint6, joint6→flange) [m].
        joint_limits_rad: per joint (low, high) [rad].
        max_speed_rad_s: per-joint speed limit [rad/s]; MuJoCo has no such attribute, so the
            simulator clips commands with these.
        max_torque_nm: per-joint torque limit [N·m] (actuator forcerange in the MJCF).
        link_masses_kg: masses of link1..link7 [kg].
        home_qpos_rad: the MJCF's ``home`` keyframe [rad].
        asset_path: the MJCF file.
    """

    name: str
    joint_names: tuple[str, ...]
    link_lengths_m: tuple[float, ...]
    joint_limits_rad: tuple[tuple[float, float], ...]
    max_speed_rad_s: tuple[float, ...]
    max_torque_nm: tuple[float, ...]
    link_masses_kg: tuple[float, ...]
    home_qpos_rad: tuple[float, ...]
    asset_path: Path

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if n == 0:
            raise ValueError(
                f"ArmSpec {self.name!r}: joint_names is empty, need at least one joint"
            )
        per_joint = {
            "joint_limits_rad": self.joint_limits_rad,
            "max_speed_rad_s": self.max_speed_rad_s,
            "max_torque_nm": self.max_torque_nm,
            "link_masses_kg": self.link_masses_kg,
            "home_qpos_rad": self.home_qpos_rad,
        }
        for field_name, values in per_joint.items():
            if len(values) != n:
                raise ValueError(
                    f"ArmSpec {self.name!r}: {field_name} has {len(values)} values, "
                    f"expected {n} (one per joint)"
                )
        for i, limits in enumerate(self.joint_limits_rad):
            if len(limits) != 2 or not limits[0] < limits[1]:
                raise ValueError(
                    f"ArmSpec {self.name!r}: joint_limits_rad[{i}] = {limits!r} "
                    "is not (low, high) with low < high"
                )
        positive = {
            "link_lengths_m": self.link_lengths_m,
            "max_speed_rad_s": self.max_speed_rad_s,
            "max_torque_nm": self.max_torque_nm,
            "link_masses_kg": self.link_masses_kg,
        }
        for field_name, values in positive.items():
            for i, value in enumerate(values):
                if not value > 0:
                    raise ValueError(
                        f"ArmSpec {self.name!r}: {field_name}[{i}] = {value!r} must be > 0"
                    )
        home_and_limits = zip(self.home_qpos_rad, self.joint_limits_rad, strict=True)
        for i, (q, (low, high)) in enumerate(home_and_limits):
            if not low <= q <= high:
                raise ValueError(
                    f"ArmSpec {self.name!r}: home_qpos_rad[{i}] = {q!r} is outside "
                    f"joint_limits_rad[{i}] = ({low!r}, {high!r})"
                )


@dataclass(frozen=True)
class CameraSpec:
    """A depth camera's figures.

    Attributes:
        fovy_deg: vertical field of view [deg] (MuJoCo's camera ``fovy``).
        modes: depth image sizes (width, height) [px]; the first is the default.
        rate_hz: frame rate of the default mode [Hz].
        range_min_m: nearest depth returned [m]; nearer reads as invalid (0).
        range_max_m: farthest depth returned [m].
        baseline_m: projector–camera baseline of the structured-light sensor [m].
    """

    fovy_deg: float
    modes: tuple[tuple[int, int], ...]
    rate_hz: float
    range_min_m: float
    range_max_m: float
    baseline_m: float

    def __post_init__(self) -> None:
        if not 0 < self.fovy_deg < 180:
            raise ValueError(f"CameraSpec: fovy_deg = {self.fovy_deg!r} must be in (0, 180)")
        if not self.modes:
            raise ValueError("CameraSpec: modes is empty, need at least one (width, height)")
        for mode in self.modes:
            if len(mode) != 2 or not all(isinstance(v, int) and v > 0 for v in mode):
                raise ValueError(
                    f"CameraSpec: mode {mode!r} must be (width, height) in positive integer pixels"
                )
        if not self.rate_hz > 0:
            raise ValueError(f"CameraSpec: rate_hz = {self.rate_hz!r} must be > 0")
        if not 0 < self.range_min_m < self.range_max_m:
            raise ValueError(
                f"CameraSpec: range ({self.range_min_m!r}, {self.range_max_m!r}) m must satisfy "
                "0 < range_min_m < range_max_m"
            )
        if not self.baseline_m > 0:
            raise ValueError(f"CameraSpec: baseline_m = {self.baseline_m!r} must be > 0")

    def horizontal_fov_deg(self, width_px: int, height_px: int) -> float:
        """Horizontal FOV [deg] of a pinhole with this vertical FOV at width × height pixels."""
        if width_px <= 0 or height_px <= 0:
            raise ValueError(
                f"image size {width_px}x{height_px} px must have positive width and height"
            )
        half_fovy_rad = math.radians(self.fovy_deg) / 2
        return math.degrees(2 * math.atan(width_px / height_px * math.tan(half_fovy_rad)))


IIWA14 = ArmSpec(
    name="iiwa14",
    joint_names=_JOINT_NAMES,
    # [D6] shoulder 0.36 m above the base, elbow 0.42 m and wrist 0.40 m further, flange 0.126 m.
    link_lengths_m=(0.36, 0.42, 0.40, 0.126),
    # [D6] ±170, ±120, ±170, ±120, ±170, ±120, ±175 deg.
    joint_limits_rad=_symmetric_limits_rad((170, 120, 170, 120, 170, 120, 175)),
    # [D6] 85, 85, 100, 75, 130, 135, 135 deg/s.
    max_speed_rad_s=_rad((85, 85, 100, 75, 130, 135, 135)),
    # [D6] 320, 320, 176, 176, 110, 40, 40 N·m.
    max_torque_nm=(320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0),
    # [D6] about 5.8, 6.4, 3.5, 3.5, 3.5, 1.8, 1.2 kg.
    link_masses_kg=(5.8, 6.4, 3.5, 3.5, 3.5, 1.8, 1.2),
    # [D6] home [0, 45, 0, -90, 0, 0, 0] deg.
    home_qpos_rad=_rad((0, 45, 0, -90, 0, 0, 0)),
    asset_path=ASSETS_DIR / "iiwa14" / "iiwa14.xml",
)

LWR4 = ArmSpec(
    name="lwr4",
    joint_names=_JOINT_NAMES,
    # [D6] shoulder 0.31 m, upper arm 0.40 m, forearm 0.39 m, flange 0.078 m.
    link_lengths_m=(0.31, 0.40, 0.39, 0.078),
    # [D6] ±170/±120 alternating, ±170 deg on the last joint.
    joint_limits_rad=_symmetric_limits_rad((170, 120, 170, 120, 170, 120, 170)),
    # [PUB] 110, 110, 128, 128, 204, 184, 184 deg/s.
    max_speed_rad_s=_rad((110, 110, 128, 128, 204, 184, 184)),
    # [PUB] 176, 176, 100, 100, 100, 38, 38 N·m.
    max_torque_nm=(176.0, 176.0, 100.0, 100.0, 100.0, 38.0, 38.0),
    # [MJCF] assets/lwr4/lwr4.xml: estimates totalling 16 kg with the base.
    link_masses_kg=(2.7, 2.7, 2.5, 2.4, 1.7, 1.8, 0.3),
    # [MJCF] assets/lwr4/lwr4.xml: chosen elbow-up pose, tool horizontal along base +x.
    home_qpos_rad=_rad((0, 45, 0, -45, 0, 90, 0)),
    asset_path=ASSETS_DIR / "lwr4" / "lwr4.xml",
)

XTION = CameraSpec(
    # [D5] FOV 58° × 45°: MuJoCo's fovy is the vertical one.
    fovy_deg=45.0,
    # [D5] depth 640×480 at 30 Hz (default), 320×240 at 60 Hz.
    modes=((640, 480), (320, 240)),
    rate_hz=30.0,
    # [D5] working range 0.8–3.5 m.
    range_min_m=0.8,
    range_max_m=3.5,
    # [D5] baseline about 75 mm.
    baseline_m=0.075,
)
