"""Mass matrix and bias of one Forbal-5 sample on Python floats (the simulator's per-step call).

:class:`~forbal_core.dynamics_paths.ReferencePath` evaluates the frames of
:mod:`forbal_core.frames` with numpy over the motion and the n unit velocities, ~4 ms per sample
of which nearly all is numpy call overhead on 3-vectors. :class:`SpatialFloats` does the same for
one sample in plain Python (~10x less): the frames of ``frames.frame_motion`` for the spatial
variant (mount ``Rz(q0)``, the five-bar and the EE motor turning about y in the mount frame, the
implement about the motor's z), then the reference formulas

    M = sum_f m_f Jv_f^T Jv_f + Jw_f^T I_f Jw_f,
    h = sum_f Jv_f^T m_f (a_f - g) + Jw_f^T (I_f alpha_f + w_f x I_f w_f)   (qdd = 0),

``I_f = R_f J_f R_f^T`` about the CoM. :class:`~forbal_core.dynamics.DynamicsModel` checks it
against the reference path when it is built and drops it on any disagreement.
"""

from __future__ import annotations

from math import cos, sin

from forbal_core.dynamics_paths import Lumped
from forbal_core.robot import Robot

V3 = tuple[float, float, float]
M3 = tuple[V3, V3, V3]  # rows


def _cross(a: V3, b: V3) -> V3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _mv(R: M3, x: V3) -> V3:
    r0, r1, r2 = R
    return (
        r0[0] * x[0] + r0[1] * x[1] + r0[2] * x[2],
        r1[0] * x[0] + r1[1] * x[1] + r1[2] * x[2],
        r2[0] * x[0] + r2[1] * x[1] + r2[2] * x[2],
    )


def _mm(A: M3, B: M3) -> M3:
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return (
        (
            A[0][0] * b00 + A[0][1] * b10 + A[0][2] * b20,
            A[0][0] * b01 + A[0][1] * b11 + A[0][2] * b21,
            A[0][0] * b02 + A[0][1] * b12 + A[0][2] * b22,
        ),
        (
            A[1][0] * b00 + A[1][1] * b10 + A[1][2] * b20,
            A[1][0] * b01 + A[1][1] * b11 + A[1][2] * b21,
            A[1][0] * b02 + A[1][1] * b12 + A[1][2] * b22,
        ),
        (
            A[2][0] * b00 + A[2][1] * b10 + A[2][2] * b20,
            A[2][0] * b01 + A[2][1] * b11 + A[2][2] * b21,
            A[2][0] * b02 + A[2][1] * b12 + A[2][2] * b22,
        ),
    )


def _add(a: V3, b: V3) -> V3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _scale(s: float, a: V3) -> V3:
    return (s * a[0], s * a[1], s * a[2])


def _dot(a: V3, b: V3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _plane(a: float) -> M3:
    c, s = cos(a), sin(a)
    return ((c, 0.0, -s), (0.0, 1.0, 0.0), (s, 0.0, c))


def _rot_z(a: float) -> M3:
    c, s = cos(a), sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


class SpatialFloats:
    """M and h of one sample of a spatial Forbal (joints q0, q11, q21, q3, q4) on floats.

    Args:
        robot: A spatial robot (``robot.is_spatial``).
        lumped: Its bodies merged per frame (:func:`~forbal_core.dynamics_paths.lump`).
        gravity_m_s2: g.
    """

    def __init__(self, robot: Robot, lumped: Lumped, gravity_m_s2: float) -> None:
        assert robot.is_spatial
        names = robot.joint_names
        self._i = [names.index(j) for j in ("q0", "q11", "q21", "q3", "q4")]
        g = robot.geometry
        self.l, self.le = g.link_length_m, g.tool_extension_m
        self.pbx, self.pbz = g.base_point_m
        self.y11, self.y21 = g.joint_y_m
        self.yc, self.ytool = g.closed_loop_y_m, g.tool_y_m
        self.pme: V3 = tuple(float(x) for x in g.implement_offset_m)  # type: ignore[assignment]
        self.frames = lumped.frames
        self.mass: list[float] = lumped.mass.tolist()
        self.com: list[V3] = [tuple(c) for c in lumped.com.tolist()]
        self.inertia: list[M3] = [
            tuple(tuple(r) for r in J)  # type: ignore[misc]
            for J in lumped.inertia.tolist()
        ]
        self.g: V3 = (0.0, 0.0, -gravity_m_s2)

    def _local(
        self, q: list[float], dirs: list[list[float]]
    ) -> dict[str, tuple[M3, V3, list[V3], list[V3], V3, V3]]:
        """Frames in the mount frame B: ``(R, p, [v per dir], [w per dir], a, alpha)``, with
        the accelerations for ``dirs[0]`` at zero joint acceleration."""
        _, i11, i21, i3, i4 = self._i
        ang = {"a11": -q[i11], "a21": q[i21], "am": -q[i11] - q[i3]}
        rates = [{"a11": -d[i11], "a21": d[i21], "am": -d[i11] - d[i3]} for d in dirs]
        u = {k: (cos(a), 0.0, sin(a)) for k, a in ang.items()}
        nn = {k: (-sin(a), 0.0, cos(a)) for k, a in ang.items()}
        l, le = self.l, self.le
        planar = {
            "link11": ([], "a11", self.y11),
            "link21": ([], "a21", self.y21),
            "link12": ([(l, "a11")], "a21", self.y11),
            "link22": ([(l, "a21")], "a11", self.y21),
            "ee": ([(l, "a21"), (l, "a11")], "a11", self.yc),
            "motor": ([(l, "a21"), (l + le, "a11")], "am", self.ytool),
        }
        out: dict[str, tuple[M3, V3, list[V3], list[V3], V3, V3]] = {}
        zero: V3 = (0.0, 0.0, 0.0)
        for name, (terms, k, y) in planar.items():
            p: V3 = (self.pbx, y, self.pbz)
            a: V3 = zero
            for length, kk in terms:
                p = _add(p, _scale(length, u[kk]))
                ad = rates[0][kk]
                a = _add(a, _scale(-length * ad * ad, u[kk]))
            vs = []
            for r in rates:
                v: V3 = zero
                for length, kk in terms:
                    v = _add(v, _scale(length * r[kk], nn[kk]))
                vs.append(v)
            ws: list[V3] = [(0.0, -r[k], 0.0) for r in rates]
            out[name] = (_plane(ang[k]), p, vs, ws, a, zero)
        Rm, pm, vms, wms, am_, _ = out["motor"]
        rm = _mv(Rm, self.pme)
        zm: V3 = (Rm[0][2], Rm[1][2], Rm[2][2])
        vs = [_add(vm, _cross(wm, rm)) for vm, wm in zip(vms, wms, strict=True)]
        ws = [_add(wm, _scale(d[i4], zm)) for wm, d in zip(wms, dirs, strict=True)]
        wm0 = wms[0]
        a = _add(am_, _cross(wm0, _cross(wm0, rm)))
        al = _scale(dirs[0][i4], _cross(wm0, zm))
        out["implement"] = (_mm(Rm, _rot_z(q[i4])), _add(pm, rm), vs, ws, a, al)
        return out

    def mass_and_bias(
        self, q: list[float], qd: list[float]
    ) -> tuple[list[list[float]], list[float]]:
        """``(M (n, n) without rotor inertia, h (n,))`` at ``(q, qd)``, lists of floats."""
        n = len(q)
        i0 = self._i[0]
        dirs = [qd] + [[1.0 if j == k else 0.0 for j in range(n)] for k in range(n)]
        local = self._local(q, dirs)
        R0 = _rot_z(q[i0])
        z: V3 = (0.0, 0.0, 1.0)
        w0s = [_scale(d[i0], z) for d in dirs]
        zero: V3 = (0.0, 0.0, 0.0)
        M = [[0.0] * n for _ in range(n)]
        bias = [0.0] * n
        for f, name in enumerate(self.frames):
            if name == "mount":
                R = R0
                vs = [zero] * (n + 1)
                ws = [_mv(R0, w0) for w0 in w0s]
                a_o, al = zero, zero
            else:
                Rl, pl, vls, wls, a_l, alpha_l = local[name]
                R = _mm(R0, Rl)
                vs = [_mv(R0, _add(v, _cross(w0, pl))) for v, w0 in zip(vls, w0s, strict=True)]
                ws = [_mv(R0, _add(w, w0)) for w, w0 in zip(wls, w0s, strict=True)]
                w00, v00, w_l0 = w0s[0], vls[0], wls[0]
                aB = _add(_add(a_l, _scale(2.0, _cross(w00, v00))), _cross(w00, _cross(w00, pl)))
                a_o = _mv(R0, aB)
                al = _mv(R0, _add(alpha_l, _cross(w00, w_l0)))
            m, J = self.mass[f], self.inertia[f]
            c = _mv(R, self.com[f])
            # Inertia about the CoM in O: R J R^T.
            RJ = _mm(R, J)
            Io = _mm(RJ, ((R[0][0], R[1][0], R[2][0]), (R[0][1], R[1][1], R[2][1]),
                          (R[0][2], R[1][2], R[2][2])))  # fmt: skip
            w = ws[0]
            a_c = _add(_add(a_o, _cross(al, c)), _cross(w, _cross(w, c)))
            N = _add(_mv(Io, al), _cross(w, _mv(Io, w)))
            force = _scale(m, (a_c[0] - self.g[0], a_c[1] - self.g[1], a_c[2] - self.g[2]))
            Jv = [_add(v, _cross(wj, c)) for v, wj in zip(vs[1:], ws[1:], strict=True)]
            Jw = ws[1:]
            # Joints that do not move this body have exactly zero columns: skip them.
            act = [j for j in range(n) if any(Jv[j]) or any(Jw[j])]
            IJw = {k: _mv(Io, Jw[k]) for k in act}
            for i, j in enumerate(act):
                bias[j] += _dot(Jv[j], force) + _dot(Jw[j], N)
                Mj, Jvj, Jwj = M[j], Jv[j], Jw[j]
                for k in act[i:]:
                    Mj[k] += m * _dot(Jvj, Jv[k]) + _dot(Jwj, IJw[k])
        for j in range(n):
            for k in range(j + 1, n):
                M[k][j] = M[j][k]
        return M, bias
