"""MJCF tabletop scene: a mocap-driven 2-finger gripper, task objects, a global and a wrist camera.

Frames: the table top is the plane z = 0, x points away from the global camera, y to its left.
The gripper's body frame is its tool centre point (TCP, between the fingertips); at the identity
orientation the fingers point straight down, so the usual top-down poses have a rotation vector
near zero (no wrap-around at pi).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diffusion_framework.data.contract import GLOBAL_CAMERA, WRIST_CAMERA

FINGER_TRAVEL = 0.045  # metres each finger slides outwards from the centre line
PHYSICS_TIMESTEP = 0.004  # seconds per physics step, unless conf/robot/sim.yaml says otherwise
FINGER_HALF_THICKNESS = 0.006
PALM_HEIGHT = 0.075  # palm centre above the TCP


def _geom_half_height(kind: str, size, where: str) -> float:
    """Half the vertical extent of an upright geom of MuJoCo type `kind` with `size`."""
    if kind == "box":
        return size[2]
    if kind in ("cylinder", "capsule"):
        return size[1] + (size[0] if kind == "capsule" else 0.0)
    if kind == "sphere":
        return size[0]
    raise ValueError(f"{where}: unsupported kind {kind!r} (box, cylinder, capsule, sphere)")


@dataclass(frozen=True)
class Part:
    """One geom of a compound object. `pos` is in the object's drawing frame (z up from any datum);
    a part turns only about z (`yaw`, degrees). A capsule may instead span `fromto` (two points)."""

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    fromto: tuple[float, ...] | None = None
    rgba: tuple[float, float, float, float] | None = None  # None: the object's colour

    def z_range(self) -> tuple[float, float]:
        if self.fromto is not None:
            zs = (self.fromto[2], self.fromto[5])
            return min(zs) - self.size[0], max(zs) + self.size[0]
        h = _geom_half_height(self.kind, self.size, "part")
        return self.pos[2] - h, self.pos[2] + h


def ring_parts(radius: float, tube: float, n: int = 16, z: float | None = None,
               rgba: tuple[float, float, float, float] | None = None) -> tuple[Part, ...]:
    """A torus of centre-line `radius` and tube radius `tube` as `n` capsules, lying flat at height `z`
    (default: resting on z = 0)."""
    z = tube if z is None else z
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    pts = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    return tuple(Part("capsule", (tube,), fromto=(*pts[i], z, *pts[i + 1], z), rgba=rgba) for i in range(n))


def band_parts(radius: float, thickness: float, height: float, n: int = 16,
               rgba: tuple[float, float, float, float] | None = None) -> tuple[Part, ...]:
    """A band-shaped ring (a short tube of mean `radius`, wall `thickness`, `height`) as `n` boxes
    standing on z = 0, the first centred on the +x axis. Flat faces give a two-finger pinch a firm hold."""
    half_len = radius * np.tan(np.pi / n)  # neighbours meet at the mean radius; no corner stands proud
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return tuple(Part("box", (half_len, thickness / 2, height / 2),
                      pos=(radius * np.cos(t), radius * np.sin(t), height / 2),
                      yaw=float(np.degrees(t)) + 90.0, rgba=rgba) for t in a)


@dataclass(frozen=True)
class ObjectSpec:
    """A task object: one geom of MuJoCo type `kind` (box, cylinder, capsule, sphere), or with
    `kind="compound"` the geoms `parts`. Free-floating unless `fixed` (welded where it is placed).

    `grasp_point`: where the TCP grasps it, in the object frame, the fingers closing along the
    object's y axis; None: on the centre line (the expert picks the height and yaw).
    `insert_depth`: as a receptacle, how far below its top a placed object is let go (a peg).
    """

    name: str
    kind: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    mass: float = 0.1
    friction: tuple[float, float, float] = (1.2, 0.02, 0.001)
    parts: tuple[Part, ...] = ()
    fixed: bool = False
    grasp_point: tuple[float, float, float] | None = None
    insert_depth: float = 0.0

    @property
    def half_height(self) -> float:
        """Height of the object's centre above the table when it stands upright."""
        if self.kind == "compound":
            low, high = self._parts_z()
            return (high - low) / 2
        return _geom_half_height(self.kind, self.size, f"object {self.name!r}")

    def _parts_z(self) -> tuple[float, float]:
        if not self.parts:
            raise ValueError(f"object {self.name!r}: a compound object needs parts")
        ranges = [p.z_range() for p in self.parts]
        return min(r[0] for r in ranges), max(r[1] for r in ranges)

    @property
    def centre_z(self) -> float:
        """Height of the body frame in the parts' drawing frame (the middle of their extent)."""
        return sum(self._parts_z()) / 2


@dataclass
class CameraPlacement:
    """A fixed camera looking from `pos` at `lookat` with vertical field of view `fovy` (degrees)."""

    pos: tuple[float, float, float] = (0.38, 0.0, 0.62)
    lookat: tuple[float, float, float] = (-0.02, 0.0, 0.02)
    fovy: float = 48.0


@dataclass(frozen=True)
class SceneSpec:
    objects: tuple[ObjectSpec, ...]
    global_camera: CameraPlacement = field(default_factory=CameraPlacement)
    wrist_fovy: float = 75.0
    timestep: float = PHYSICS_TIMESTEP
    image_size: tuple[int, int] = (96, 96)
    home: tuple[float, float, float] = (0.0, 0.0, 0.25)


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def look_at_xyaxes(pos, lookat) -> np.ndarray:
    """MJCF `xyaxes` of a camera at `pos` looking at `lookat` with the world z axis up in the image."""
    forward = np.asarray(lookat, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:  # looking straight down: keep +x up in the image
        right = np.array([0.0, -1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def _geom_xml(obj: ObjectSpec) -> str:
    common = f'friction="{_fmt(obj.friction)}" condim="4" solref="0.004 1"'
    if obj.kind != "compound":
        return f"""
      <geom name="{obj.name}_geom" type="{obj.kind}" size="{_fmt(obj.size)}" rgba="{_fmt(obj.rgba)}"
            mass="{obj.mass}" {common}/>"""
    mass, dz = obj.mass / len(obj.parts), obj.centre_z
    geoms = []
    for i, p in enumerate(obj.parts):
        if p.fromto is not None:
            where = f'fromto="{_fmt(np.subtract(p.fromto, (0, 0, dz, 0, 0, dz)))}"'
        else:
            where = f'pos="{_fmt(np.subtract(p.pos, (0, 0, dz)))}" euler="0 0 {p.yaw:.6g}"'
        geoms.append(f"""
      <geom name="{obj.name}_part{i}" type="{p.kind}" size="{_fmt(p.size)}" {where}
            rgba="{_fmt(p.rgba or obj.rgba)}" mass="{mass:.6g}" {common}/>""")
    return "".join(geoms)


def _object_xml(obj: ObjectSpec, index: int) -> str:
    # parked out of the way; tasks place objects in Simulation.reset
    park = (0.3 + 0.1 * index, 0.45, obj.half_height + 0.001)
    joint = "" if obj.fixed else f"""
      <freejoint name="{obj.name}_joint"/>"""
    return f"""
    <body name="{obj.name}" pos="{_fmt(park)}">{joint}{_geom_xml(obj)}
    </body>"""


def build_scene_xml(spec: SceneSpec) -> str:
    """The complete MJCF document for `spec`."""
    height, width = spec.image_size
    cam = spec.global_camera
    finger_z = 0.035
    objects = "".join(_object_xml(o, i) for i, o in enumerate(spec.objects))
    return f"""<mujoco model="tabletop">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="{spec.timestep}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{max(width, 64)}" offheight="{max(height, 64)}"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.45 0.35" rgb2="0.5 0.41 0.32" width="64" height="64"/>
    <material name="table" texture="grid" texrepeat="6 6"/>
  </asset>
  <default>
    <geom solref="0.004 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="table" type="box" pos="0 0 -0.02" size="0.45 0.55 0.02" material="table" friction="0.8 0.01 0.001"/>
    <camera name="{GLOBAL_CAMERA}" pos="{_fmt(cam.pos)}" xyaxes="{_fmt(look_at_xyaxes(cam.pos, cam.lookat))}" fovy="{cam.fovy}"/>
    <body name="eef_target" mocap="true" pos="{_fmt(spec.home)}"/>
    <body name="gripper" pos="{_fmt(spec.home)}" gravcomp="1">
      <freejoint name="gripper_joint"/>
      <geom name="palm" type="box" pos="0 0 {PALM_HEIGHT}" size="0.022 0.06 0.012" rgba="0.25 0.25 0.28 1" mass="0.4"/>
      <geom name="wrist" type="cylinder" pos="0 0 {PALM_HEIGHT + 0.05}" size="0.025 0.04" rgba="0.6 0.6 0.62 1" mass="0.2"/>
      <camera name="{WRIST_CAMERA}" pos="-0.055 0 {PALM_HEIGHT + 0.01}" euler="0 -18 -90" fovy="{spec.wrist_fovy}"/>
      <body name="finger_left" pos="0 0 0" gravcomp="1">
        <joint name="finger_left_joint" type="slide" axis="0 1 0" range="0 {FINGER_TRAVEL}" damping="2" armature="0.01"/>
        <geom name="finger_left_geom" type="box" pos="0 {FINGER_HALF_THICKNESS} {finger_z}" size="0.011 {FINGER_HALF_THICKNESS} 0.037"
              rgba="0.85 0.85 0.88 1" mass="0.05" friction="1.5 0.05 0.002" condim="6"/>
      </body>
      <body name="finger_right" pos="0 0 0" gravcomp="1">
        <joint name="finger_right_joint" type="slide" axis="0 -1 0" range="0 {FINGER_TRAVEL}" damping="2" armature="0.01"/>
        <geom name="finger_right_geom" type="box" pos="0 {-FINGER_HALF_THICKNESS} {finger_z}" size="0.011 {FINGER_HALF_THICKNESS} 0.037"
              rgba="0.85 0.85 0.88 1" mass="0.05" friction="1.5 0.05 0.002" condim="6"/>
      </body>
    </body>{objects}
  </worldbody>
  <equality>
    <weld name="eef_weld" body1="eef_target" body2="gripper" solref="0.01 1" solimp="0.95 0.99 0.001"/>
  </equality>
  <contact>
    <exclude body1="gripper" body2="finger_left"/>
    <exclude body1="gripper" body2="finger_right"/>
    <exclude body1="finger_left" body2="finger_right"/>
  </contact>
  <actuator>
    <position name="finger_left_act" joint="finger_left_joint" kp="800" ctrlrange="0 {FINGER_TRAVEL}" forcerange="-25 25"/>
    <position name="finger_right_act" joint="finger_right_joint" kp="800" ctrlrange="0 {FINGER_TRAVEL}" forcerange="-25 25"/>
  </actuator>
</mujoco>
"""
