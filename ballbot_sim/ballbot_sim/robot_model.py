"""The ballbot's URDF and its fixed transforms, generated from the model parameters (Table 1).

One source for the geometry: :class:`~ballbot_sim.dynamics.ModelParams` (``config/model.yaml``)
and the omniwheel layout of :mod:`ballbot_sim.dynamics` (zenith ``alpha``, azimuths 0, 120,
240 deg, contact direction ``n_i``, axle ``m_i``). Links: ``base_link`` (the body frame at the
ball centre), ``ball`` (sphere of radius r_b at the origin: it looks the same whatever the tilt),
``body`` (a cylinder up to the COM height l), ``wheel_i_mount`` (fixed, at (r_b + r_c) n_i, z
along the axle m_i) and ``wheel_i_link`` (a cylinder of radius r_c) on the continuous joint
``wheel_i`` (the names of ``joint_states`` and of the torque command). The fixed joints go on
``/tf_static``; the wheel joints' transforms (their angle) on ``/tf`` with ``joint_states``; the
body tilts on the ball through ``/tf`` odom -> base_link.
"""

from __future__ import annotations

import math

import numpy as np

from ballbot_sim.dynamics import ModelParams, wheel_directions

BODY_RADIUS = 0.08  # m, display only (the paper gives no body shape)
WHEEL_WIDTH = 0.02  # m, display only


def shortest_arc_quaternion(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(x, y, z, w) of the smallest rotation taking unit vector ``a`` (3,) onto unit ``b`` (3,).

    In numpy rather than scipy's ``Rotation.align_vectors``: importing ``scipy.spatial`` cost
    every node that loads this module 0.3-0.6 s of start-up. ``a`` and ``b`` must not be
    opposite (the wheel axles are not).
    """
    q = np.concatenate([np.cross(a, b), [1.0 + float(np.dot(a, b))]])
    return q / np.linalg.norm(q)


def quaternion_rpy(quat) -> np.ndarray:
    """URDF roll, pitch, yaw [rad] (3,) of (x, y, z, w): fixed axes x, then y, then z."""
    x, y, z, w = (float(v) for v in quat)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def fixed_frames(params: ModelParams) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(child, translation (3,) [m], quaternion (x, y, z, w)) of each fixed joint from base_link."""
    frames = [("ball", np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])),
              ("body", np.array([0.0, 0.0, params.l / 2]), np.array([0.0, 0.0, 0.0, 1.0]))]
    for i, (n_i, _, m_i) in enumerate(wheel_directions(params), start=1):
        # the wheel's z axis along its axle m_i (a URDF cylinder's axis is its z)
        quat = shortest_arc_quaternion(np.array([0.0, 0.0, 1.0]), np.asarray(m_i, float))
        frames.append((f"wheel_{i}_mount", (params.r_b + params.r_c) * n_i, quat))
    return frames


def wheel_quaternion(angle: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of wheel_i_link in wheel_i_mount at wheel angle ``angle`` [rad] (about z)."""
    return 0.0, 0.0, math.sin(angle / 2.0), math.cos(angle / 2.0)


def urdf(params: ModelParams) -> str:
    """The URDF text (robot name ``ballbot``)."""
    shapes = {"ball": f'<sphere radius="{params.r_b:g}"/>',
              "body": f'<cylinder radius="{BODY_RADIUS:g}" length="{params.l:g}"/>'}
    lines = ['<?xml version="1.0"?>', '<robot name="ballbot">', '  <link name="base_link"/>']
    wheel = f'<cylinder radius="{params.r_c:g}" length="{WHEEL_WIDTH:g}"/>'
    for child, xyz, quat in fixed_frames(params):
        rpy = quaternion_rpy(quat)
        visual = (f"<visual><geometry>{shapes[child]}</geometry></visual>" if child in shapes
                  else "")
        lines += [f'  <link name="{child}">{visual}</link>',
                  f'  <joint name="{child}_joint" type="fixed"><parent link="base_link"/>'
                  f'<child link="{child}"/><origin xyz="{" ".join(f"{v:.6g}" for v in xyz)}" '
                  f'rpy="{" ".join(f"{v:.6g}" for v in rpy)}"/></joint>']
        if child.endswith("_mount"):
            name = child[:-len("_mount")]
            lines += [f'  <link name="{name}_link"><visual><geometry>{wheel}</geometry>'
                      '</visual></link>',
                      f'  <joint name="{name}" type="continuous"><parent link="{child}"/>'
                      f'<child link="{name}_link"/><axis xyz="0 0 1"/></joint>']
    lines.append("</robot>")
    return "\n".join(lines) + "\n"
