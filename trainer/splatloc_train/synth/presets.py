"""Named generator configurations, sized for a 2-core CPU machine."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from splatloc_rt.camera import Camera

from .layout import LayoutConfig
from .sensor import KinectConfig, SensorConfig
from .trajectory import TrajectoryConfig

REPLICA_CAMERA = Camera(320.0, 320.0, 319.5, 239.5, 640, 480)
"""Semantic-NeRF Replica intrinsics (habitat, 90 degree hfov); other sizes scale it."""


@dataclass(frozen=True)
class Preset:
    """Everything that defines a generated scene except the seed."""

    name: str
    """Preset name (recorded in meta.json)."""
    size: tuple[int, int]
    """Default image (width, height); the camera is REPLICA_CAMERA scaled to it."""
    layout: LayoutConfig
    """Rooms, furniture, posters."""
    train: TrajectoryConfig
    """Training sequence (Sequence_1)."""
    test: TrajectoryConfig
    """Test sequence (Sequence_2)."""
    overlap: str = "replica"
    """Default train/test overlap: "high", "replica" or "low"."""
    supersample: int = 2
    """Colour samples per pixel along each axis (depth is always the pixel centre)."""
    sensor: SensorConfig = field(default_factory=SensorConfig)
    """Colour camera pipeline."""
    kinect: KinectConfig = field(default_factory=KinectConfig)
    """Depth model used with ``--depth-noise kinect``."""
    low_overlap_light: float = 0.8
    """Test-sequence light scale under ``overlap="low"`` (photometric shift)."""
    low_overlap_height: tuple[float, float] = (0.9, 1.15)
    """Test-sequence camera heights under ``overlap="low"``."""

    def camera(self, size: tuple[int, int] | None = None) -> Camera:
        """The preset's camera at ``size`` (default: the preset's own)."""
        w, h = size or self.size
        return REPLICA_CAMERA.scaled(w, h)


PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        name="tiny",
        size=(320, 240),
        layout=LayoutConfig(
            room_width=(3.6, 4.2), depth=(3.6, 4.2), furniture=(3, 4), posters=(6, 8)
        ),
        train=TrajectoryConfig(frames=40, step_m=0.03),
        test=TrajectoryConfig(frames=20, step_m=0.03),
        overlap="high",
    ),
    "room": Preset(
        name="room",
        size=(640, 480),
        layout=LayoutConfig(),
        train=TrajectoryConfig(frames=300, step_m=0.025),
        test=TrajectoryConfig(frames=150, step_m=0.025),
    ),
    "apartment": Preset(
        name="apartment",
        size=(640, 480),
        layout=LayoutConfig(rooms=3, room_width=(3.8, 5.0)),
        train=TrajectoryConfig(frames=450, step_m=0.03),
        test=TrajectoryConfig(frames=225, step_m=0.03),
    ),
}
"""``tiny`` for tests (seconds), ``room`` the demo default (Replica-like single
room), ``apartment`` three rooms joined by doorways."""


def get_preset(name: str | Preset, **overrides: object) -> Preset:
    """A preset by name, optionally with fields replaced."""
    if isinstance(name, Preset):
        preset = name
    elif name in PRESETS:
        preset = PRESETS[name]
    else:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return replace(preset, **overrides) if overrides else preset
