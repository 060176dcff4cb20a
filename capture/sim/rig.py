"""The virtual rig's geometry: camera, projector and turntable, like the original 2010 device.

Set-up (turntable frame: origin on the axis at the table top, z up, x toward the camera):

- camera 500 mm from the turntable axis (horizontally), looking at the axis point 70 mm
  above the table, so tilted 12° downward: the table top is seen at a grazing angle;
  field of view 280 mm wide at the axis (f ≈ 3740 px at 2048 px, a 12 mm lens on a
  3.2 µm-pixel 1/2" sensor);
- projector (800 × 600 DLP) beside it to the camera's right, on a horizontal baseline
  along the camera's x axis, aimed at the same point: 20° between the two viewing
  directions. Projector columns are therefore roughly vertical in the camera image and
  cut the camera rows. Its field is ~320 mm wide at the axis;
- Brown distortion on both: camera k1 = -0.14, k2 = 0.09 (about 1.5 % barrel in the
  corners), a little decentring; the projector about a third of that;
- a turntable disc 250 mm across and 4 mm thick, light grey, top face on z = 0.

``RigGeometry`` varies the set-up (triangulation angle, projector side, tilt, distance,
distortion, and a scale for taller or smaller objects); ``rig_calibration(params)`` gives the
calibration a ``SimRigParams`` asks for, ``default_rig_calibration()`` the 2010 device's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from pipeline.session import CALIBRATION_FORMAT, Calibration, Intrinsics, RigidPose, Turntable

#: Horizontal distance from the camera centre to the turntable axis, mm.
CAMERA_DISTANCE_MM = 500.0
#: Height above the table of the axis point both devices aim at, mm.
AIM_HEIGHT_MM = 70.0
#: Downward tilt of the camera's optical axis, degrees.
CAMERA_TILT_DEG = 12.0
#: Width of the camera's field of view at the aim point, mm.
CAMERA_FOV_MM = 280.0
#: Angle between the camera's and the projector's viewing directions, degrees.
TRIANGULATION_ANGLE_DEG = 20.0
#: Width of the projector's field at the aim point, mm.
PROJECTOR_FOV_MM = 320.0
#: Small roll of the projector about its optical axis (a real mount is never perfect), degrees.
PROJECTOR_ROLL_DEG = 0.4

CAMERA_DIST = (-0.14, 0.09, 0.0006, -0.0004, 0.0)
PROJECTOR_DIST = (-0.05, 0.02, 0.0003, -0.0002, 0.0)
# Principal point offsets from the image centre at the nominal size, px.
_CAMERA_PP_OFFSET = (6.0, -4.5)
_PROJECTOR_PP_OFFSET = (4.0, 12.0)
_NOMINAL_CAMERA = (2048, 1536)
_NOMINAL_PROJECTOR = (800, 600)

#: Height of the object the nominal fields of view and aim height are set for (the bust), mm.
REFERENCE_OBJECT_HEIGHT_MM = 152.0

#: Turntable disc: radius and thickness (mm). Its albedo is a SimRigParams field.
DISC_RADIUS_MM = 125.0
DISC_THICKNESS_MM = 4.0


def _look_at(centre: np.ndarray, target: np.ndarray, up: np.ndarray, roll_deg: float = 0.0) -> np.ndarray:
    """Rotation whose rows are the device's x, y, z axes (OpenCV: x right, y down, z forward)."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)  # right = forward x up (y is down)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z])
    if roll_deg:
        a = np.deg2rad(roll_deg)
        c, s = np.cos(a), np.sin(a)
        r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ r
    return r


def _intrinsics(
    size: tuple[int, int],
    nominal: tuple[int, int],
    fov_mm: float,
    distance_mm: float,
    pp_offset: tuple[float, float],
    dist: tuple[float, ...],
) -> Intrinsics:
    """Pinhole intrinsics for ``size``, scaled from the nominal size so the field of view is kept.

    Scaling keeps OpenCV's pixel-centre convention: x_small = (x_nominal + 0.5) s - 0.5.
    """
    w, h = size
    s = w / nominal[0]
    f_nominal = (nominal[0] / 2.0) / (fov_mm / 2.0 / distance_mm)
    f = f_nominal * s
    cx = (nominal[0] / 2.0 + pp_offset[0]) * s - 0.5
    cy = (nominal[1] / 2.0 + pp_offset[1]) * (h / nominal[1]) - 0.5
    return Intrinsics(width=w, height=h, K=[[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]], dist=list(dist))


@dataclass(frozen=True)
class RigGeometry:
    """The virtual rig's set-up (defaults: the 2010 device, the module docstring).

    Lengths in mm, angles in degrees; ``scale`` multiplies the aim height and both fields of
    view (the rig set up for an object ``scale`` times the bust's height). Distortion
    tuples are OpenCV's (k1, k2, p1, p2, k3).
    """

    triangulation_angle_deg: float = TRIANGULATION_ANGLE_DEG
    projector_side: str = "right"
    camera_tilt_deg: float = CAMERA_TILT_DEG
    camera_distance_mm: float = CAMERA_DISTANCE_MM
    camera_dist: tuple[float, ...] = CAMERA_DIST
    projector_dist: tuple[float, ...] = PROJECTOR_DIST
    scale: float = 1.0

    @property
    def aim_height_mm(self) -> float:
        return AIM_HEIGHT_MM * self.scale


def rig_geometry(params) -> RigGeometry:
    """The geometry a ``SimRigParams`` asks for (its rig and object fields)."""
    from capture.sim.objects import object_height_mm

    height = object_height_mm(params)
    return RigGeometry(
        triangulation_angle_deg=params.triangulation_angle_deg,
        projector_side=params.projector_side,
        camera_tilt_deg=params.camera_tilt_deg,
        camera_distance_mm=params.camera_distance_mm,
        camera_dist=(params.camera_k1, params.camera_k2) + CAMERA_DIST[2:],
        projector_dist=(params.projector_k1, params.projector_k2) + PROJECTOR_DIST[2:],
        scale=height / REFERENCE_OBJECT_HEIGHT_MM,
    )


def rig_calibration(params) -> Calibration:
    """The true calibration of the rig that ``params`` (a ``SimRigParams``) describes."""
    return default_rig_calibration(params.camera_size, params.projector_size, rig_geometry(params))


def default_rig_calibration(
    camera_size: tuple[int, int] = (2048, 1536),
    projector_size: tuple[int, int] = (800, 600),
    geometry: RigGeometry | None = None,
) -> Calibration:
    """The true calibration of the virtual rig (module docstring), in camera coordinates.

    camera_size, projector_size : (width, height) px. Reduced sizes keep the field of view.
    geometry : the set-up; None is the 2010 device's.
    Returns a ``pipeline.session.Calibration`` with the turntable set.
    """
    g = geometry or RigGeometry()
    # Build the rig in the turntable frame T (z up, x toward the camera), then express
    # everything in camera coordinates.
    up = np.array([0.0, 0.0, 1.0])
    aim = np.array([0.0, 0.0, g.aim_height_mm])
    tilt = np.deg2rad(g.camera_tilt_deg)
    d = g.camera_distance_mm
    cam_c = np.array([d, 0.0, g.aim_height_mm + d * np.tan(tilt)])
    r_cam = _look_at(cam_c, aim, up)  # camera-from-T rotation
    aim_dist = float(np.linalg.norm(aim - cam_c))
    baseline = aim_dist * np.tan(np.deg2rad(g.triangulation_angle_deg))
    side = 1.0 if g.projector_side == "right" else -1.0
    proj_c = cam_c + side * baseline * r_cam[0]  # along the camera's x axis
    r_proj = _look_at(proj_c, aim, up, PROJECTOR_ROLL_DEG)
    proj_dist = float(np.linalg.norm(aim - proj_c))

    # X_c = r_cam (X_T - cam_c); X_p = r_proj (X_T - proj_c) = R X_c + t.
    R = r_proj @ r_cam.T
    t = r_proj @ (cam_c - proj_c)
    origin_c = r_cam @ (np.zeros(3) - cam_c)
    axis_c = r_cam @ up

    camera = _intrinsics(
        camera_size, _NOMINAL_CAMERA, CAMERA_FOV_MM * g.scale, aim_dist, _CAMERA_PP_OFFSET, g.camera_dist
    )
    projector = _intrinsics(
        projector_size,
        _NOMINAL_PROJECTOR,
        PROJECTOR_FOV_MM * g.scale,
        proj_dist,
        _PROJECTOR_PP_OFFSET,
        g.projector_dist,
    )
    return Calibration(
        format=CALIBRATION_FORMAT,
        camera=camera,
        projector=projector,
        projector_from_camera=RigidPose(R=R.tolist(), t=t.tolist()),
        turntable=Turntable(origin=origin_c.tolist(), axis=axis_c.tolist()),
    )


def projector_aim_distance(calib: Calibration, aim_height_mm: float = AIM_HEIGHT_MM) -> float:
    """Distance (mm) from the projector centre to the turntable axis point the rig aims at.

    Used as the default focus distance and reference distance of the light falloff.
    """
    R, t = calib.projector_from_camera.R_array, calib.projector_from_camera.t_array
    proj_c = -R.T @ t
    assert calib.turntable is not None  # the virtual rig always has a turntable
    aim = calib.turntable.origin_array + aim_height_mm * calib.turntable.axis_array
    return float(np.linalg.norm(aim - proj_c))


def turntable_disc_mesh(
    radius_mm: float = DISC_RADIUS_MM, thickness_mm: float = DISC_THICKNESS_MM, sections: int = 720
) -> trimesh.Trimesh:
    """The turntable disc, object frame (it turns with the object): top face on z = 0.

    Returns a closed cylinder mesh, mm, z in [-thickness_mm, 0].
    """
    disc = trimesh.creation.cylinder(radius=radius_mm, height=thickness_mm, sections=sections)
    disc.apply_translation([0.0, 0.0, -thickness_mm / 2.0])
    return disc
