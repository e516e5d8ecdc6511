"""The two exact evaluators behind :class:`~forbal_core.dynamics.DynamicsModel` and what they use.

Bodies rigid on one frame are merged first (:func:`lump`: mass, CoM, inertia about the CoM by the
parallel-axis theorem; static base bodies kept as a mass and a first moment). Then:

* :class:`ReferencePath`: the formula of :mod:`forbal_core.dynamics` with frame motions and
  unit-velocity Jacobians from :func:`~forbal_core.frames.frame_motion`; every robot, used for
  spatial ones (Forbal-5).
* :class:`PlanarPath`: for robots whose frames all turn about y (Forbal-2) every CoM is
  ``c + sum_k Gamma_k exp(i theta_k)`` in complex ``x + i z`` with angles ``theta_k`` linear in q.
  :func:`identify_planar` identifies the coefficients from ``frame_motion``; the model checks the
  path against the reference when it is built. It is ~10x faster (the paper's trajectory 4 in
  ~0.3 ms).

The model calls both with flat ``(N, n_joints)`` samples; input checks, the reflected rotor
inertia, caching and the public API are in :mod:`forbal_core.dynamics`. See ``docs/dynamics.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import cos, sin

import numpy as np
from numpy.typing import NDArray

from forbal_core.frames import frame_motion, mass_model
from forbal_core.robot import Robot

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]

_STATIC_FRAMES = ("base",)  # frames.py: ``base`` never moves


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (length 3) of broadcast ``a`` and ``b``."""
    # np.cross is ~10x slower than this on small trailing axes.
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def mv(R: Array, x: Array) -> Array:
    """``R x`` over leading axes: ``R`` ``(..., 3, 3)``, ``x`` ``(..., 3)``."""
    return np.einsum("...ij,...j->...i", R, x)


def mtv(R: Array, x: Array) -> Array:
    """``R^T x`` over leading axes (O to frame axes for a rotation ``R``)."""
    return np.einsum("...ji,...j->...i", R, x)


@dataclass(frozen=True)
class Lumped:
    """Bodies rigid on one frame merged: per moving frame mass, CoM and inertia about the CoM."""

    frames: tuple[str, ...]
    mass: Array  # (F,)
    com: Array  # (F, 3) in the frame
    inertia: Array  # (F, 3, 3) about the CoM, frame axes
    static_mass: float
    static_moment: Array  # (3,) sum m r of static bodies in O, kg*m


def lump(robot: Robot, counter_masses: str | dict[str, float] | None) -> Lumped:
    """Merge the bodies of ``robot`` rigid on one frame, for one counter-mass configuration.

    Args:
        robot: The robot model.
        counter_masses: As for :func:`~forbal_core.frames.mass_model`.
    """
    mm = mass_model(robot, counter_masses)
    frames = [f for f in dict.fromkeys(mm.frames) if f not in _STATIC_FRAMES]
    mass, com, inertia = [], [], []
    for f in frames:
        idx = [b for b, fb in enumerate(mm.frames) if fb == f]
        m_b, c_b = mm.mass_kg[idx], mm.com_m[idx]
        m = float(m_b.sum())
        c = (m_b[:, None] * c_b).sum(axis=0) / m if m > 0.0 else np.zeros(3)
        J = np.zeros((3, 3))
        for mb, cb, Ib in zip(m_b, c_b, mm.inertia_kg_m2[idx], strict=True):
            d = cb - c
            J += Ib + mb * (d @ d * np.eye(3) - np.outer(d, d))
        mass.append(m)
        com.append(c)
        inertia.append(J)
    static = [b for b, fb in enumerate(mm.frames) if fb in _STATIC_FRAMES]
    # Static frames coincide with O (identity pose), so their CoMs are already in O.
    s_m = mm.mass_kg[static]
    return Lumped(
        frames=tuple(frames),
        mass=np.array(mass),
        com=np.array(com).reshape(-1, 3),
        inertia=np.array(inertia).reshape(-1, 3, 3),
        static_mass=float(s_m.sum()),
        static_moment=(s_m[:, None] * mm.com_m[static]).sum(axis=0),
    )


class ReferencePath:
    """The formula of :mod:`forbal_core.dynamics` with unit-velocity Jacobians from frame_motion."""

    def __init__(self, robot: Robot, lumped: Lumped, gravity: Array) -> None:
        self.robot, self.L, self.g = robot, lumped, gravity

    def _frames(self, q: Array, qd: Array | None, qdd: Array | None) -> dict[str, Array]:
        """Stacked motions ``(..., k, F, 3[,3])``; k = 0 is (qd, qdd) if given, then qd = e_j."""
        n = q.shape[-1]
        eye = np.broadcast_to(np.eye(n), (*q.shape[:-1], n, n))
        if qd is None:
            Q, QD, QDD = np.broadcast_to(q[..., None, :], eye.shape), eye, None
        else:
            assert qdd is not None
            Q = np.broadcast_to(q[..., None, :], (*q.shape[:-1], n + 1, n))
            QD = np.concatenate([qd[..., None, :], eye], axis=-2)
            QDD = np.concatenate([qdd[..., None, :], np.zeros_like(eye)], axis=-2)
        fm = frame_motion(self.robot, Q, QD, QDD)
        names = self.L.frames
        out = {k: np.stack([getattr(fm[f], k) for f in names], axis=-2) for k in ("p", "v", "w")}
        out["R"] = np.stack([fm[f].R for f in names], axis=-3)
        if qd is not None:
            out["a"] = np.stack([fm[f].a[..., 0, :] for f in names], axis=-2)
            out["alpha"] = np.stack([fm[f].alpha[..., 0, :] for f in names], axis=-2)
        return out

    def _jacobians(self, fr: dict[str, Array], first: int) -> tuple[Array, Array, Array, Array]:
        """CoM offset in O, R, Jv and Jw of the CoMs: ``(..., n, F, 3)``."""
        R = fr["R"][..., 0, :, :, :]
        c = mv(R, self.L.com)  # (..., F, 3)
        w_j = fr["w"][..., first:, :, :]
        Jv = fr["v"][..., first:, :, :] + cross(w_j, c[..., None, :, :])
        return c, R, Jv, w_j

    def _inertia_terms(self, R: Array, w: Array, al: Array) -> Array:
        """``I alpha + w x I w`` in O, ``(..., F, 3)``."""
        J = self.L.inertia
        Iw = mv(R, mv(J, mtv(R, w)))
        Ia = mv(R, mv(J, mtv(R, al)))
        return Ia + cross(w, Iw)

    def inverse(
        self, q: Array, qd: Array, qdd: Array, *, with_mass: bool = False
    ) -> tuple[Array, Array, Array, Array, Array | None]:
        """Torques and wrenches (gravity, inertial); the mass matrix too if asked (same frames)."""
        fr = self._frames(q, qd, qdd)
        c, R, Jv, Jw = self._jacobians(fr, 1)
        m = self.L.mass[:, None]
        w, al = fr["w"][..., 0, :, :], fr["alpha"]
        a = fr["a"] + cross(al, c) + cross(w, cross(w, c))
        r = fr["p"][..., 0, :, :] + c
        N = self._inertia_terms(R, w, al)
        tau_in = np.einsum("...jfi,...fi->...j", Jv, m * a) + np.einsum("...jfi,...fi->...j", Jw, N)
        tau_g = -np.einsum("...jfi,fi->...j", Jv, m * self.g)
        f_in = -(m * a).sum(axis=-2)
        m_in = -(cross(r, m * a) + N).sum(axis=-2)
        moment = (m * r).sum(axis=-2) + self.L.static_moment
        m_g = cross(moment, np.broadcast_to(self.g, moment.shape))
        f_g = np.broadcast_to((self.L.mass.sum() + self.L.static_mass) * self.g, m_g.shape)
        M = self._mass(R, Jv, Jw) if with_mass else None
        w_g, w_in = np.concatenate([f_g, m_g], -1), np.concatenate([f_in, m_in], -1)
        return tau_g, tau_in, w_g, w_in, M

    def _mass(self, R: Array, Jv: Array, Jw: Array) -> Array:
        M = np.einsum("f,...jfi,...kfi->...jk", self.L.mass, Jv, Jv)
        JwB = mtv(R[..., None, :, :, :], Jw)  # body axes
        return M + np.einsum("...jfa,fab,...kfb->...jk", JwB, self.L.inertia, JwB)

    def mass_matrix(self, q: Array) -> Array:
        """Mass matrix ``(..., n, n)`` without the reflected rotor inertia."""
        _, R, Jv, Jw = self._jacobians(self._frames(q, None, None), 0)
        return self._mass(R, Jv, Jw)

    def gravity(self, q: Array) -> Array:
        """Gravity torque ``(..., n)`` N*m."""
        _, _, Jv, _ = self._jacobians(self._frames(q, None, None), 0)
        return -np.einsum("...jfi,fi->...j", Jv, self.L.mass[:, None] * self.g)


class PlanarPath:
    """Exact fast path for robots whose moving frames all turn about y (Forbal-2).

    In complex ``x + i z`` every lumped CoM is ``c_f + sum_k Gamma_fk E_k``, ``E_k = exp(i
    theta_k)``, ``theta = theta0 + S q``; body f turns with angle ``theta_{k_f}``. ``y`` is
    constant. Everything is identified from frame_motion (see :func:`identify_planar`).
    """

    def __init__(self, L: Lumped, gravity: float, ident: dict[str, np.ndarray]) -> None:
        self.g = gravity
        self.theta0, self.S = ident["theta0"], ident["S"]  # (K,), (K, n)
        self.c0, self.G = ident["c0"], ident["Gamma"]  # (F,), (F, K) complex
        self.y = ident["y"]  # (F,)
        k_f = ident["k_f"].astype(int)
        K = self.S.shape[0]
        self.m = L.mass
        self.mG = L.mass @ self.G  # (K,) sum_f m_f Gamma_fk
        self.mGc = L.mass @ np.conj(self.G)
        self.W = np.conj(self.G).T @ (L.mass[:, None] * self.G)  # (K, K)
        jyy, jcol = np.zeros(K), np.zeros(K, dtype=complex)
        np.add.at(jyy, k_f, L.inertia[:, 1, 1])
        np.add.at(jcol, k_f, L.inertia[:, 0, 1] + 1j * L.inertia[:, 2, 1])
        self.jyy, self.jcol = jyy, jcol
        self.m_tot = float(L.mass.sum() + L.static_mass)
        self.mc0 = L.mass @ self.c0 + (L.static_moment[0] + 1j * L.static_moment[2])
        self.my = float(L.mass @ self.y + L.static_moment[1])
        # Plain-Python copies for mass_and_bias_floats (one sample: numpy calls cost more there).
        self._S_l: list[list[float]] = self.S.tolist()
        self._th0_l: list[float] = self.theta0.tolist()
        self._W_l: list[list[complex]] = self.W.tolist()
        self._gmGc_l: list[complex] = (-(-1j * gravity) * self.mGc).tolist()
        self._jyy_l: list[float] = jyy.tolist()

    def _angles(self, q: Array) -> tuple[Array, CArray]:
        th = self.theta0 + q @ self.S.T
        return th, np.exp(1j * th)

    def inverse(
        self, q: Array, qd: Array, qdd: Array, *, with_mass: bool = False
    ) -> tuple[Array, Array, Array, Array, Array | None]:
        """Same as :meth:`ReferencePath.inverse`, from the identified planar form."""
        _, E = self._angles(q)
        thd, thdd = qd @ self.S.T, qdd @ self.S.T
        A = (1j * thdd - thd**2) * E  # (N, K): d2/dt2 of E_k
        a = A @ self.G.T  # (N, F) CoM accelerations
        r = self.c0 + E @ self.G.T
        iEc = np.conj(1j * E)
        # tau_j = sum_f m_f Re(conj(dr_f/dq_j) (a_f - g)) + rotations about y.
        tau_in = np.real((iEc * ((self.m * a) @ np.conj(self.G))) @ self.S)
        tau_in += (thdd * self.jyy) @ self.S
        gc = -1j * self.g  # (0, 0, -g) as x + i z
        tau_g = np.real((iEc * (-gc * self.mGc)) @ self.S)
        f_in = -(A @ self.mG)  # complex Fx + i Fz
        ma = self.m * a
        my_in = -np.imag(np.conj(ma) * r).sum(axis=-1)  # z Fx - x Fz = Im(conj(F) r), F = -m a
        mx_in = -(np.imag(ma) @ self.y)  # y Fz
        mz_in = np.real(ma) @ self.y  # -y Fx
        rot = (self.jcol * E * (thdd + 1j * thd**2)).sum(axis=-1)  # -N, in-plane x + i z
        my_in = my_in + thdd @ self.jyy
        zeros = np.zeros(q.shape[0])
        w_in = np.stack(
            [
                np.real(f_in),
                zeros,
                np.imag(f_in),
                mx_in + np.real(rot),
                my_in,
                mz_in + np.imag(rot),
            ],
            axis=-1,
        )
        mr = self.mc0 + E @ self.mG  # sum m r (x + i z), all bodies
        gz = -self.m_tot * self.g
        w_g = np.stack(
            [
                zeros,
                zeros,
                zeros + gz,
                zeros - self.g * self.my,
                self.g * np.real(mr),
                zeros,
            ],
            axis=-1,
        )
        return tau_g, tau_in, w_g, w_in, self.mass_matrix(q) if with_mass else None

    def mass_and_bias_floats(
        self, q: list[float], qd: list[float]
    ) -> tuple[list[list[float]], list[float]]:
        """Mass matrix (without rotor inertia, not symmetrised: exactly symmetric here) and bias
        ``h(q, qd)`` of one sample on Python floats, the simulator's per-step evaluation. Same
        formulas as :meth:`mass_matrix` and :meth:`inverse` at ``qdd = 0``:
        ``M = Re(S^T diag(conj E) W diag(E) S) + S^T diag(jyy) S`` and
        ``h = S^T Re(conj(i E) (W A - i g mGc))``, ``A = -thd^2 E``, ``thd = S qd``.
        """
        S, W = self._S_l, self._W_l
        K, n = len(S), len(q)
        E: list[complex] = []
        thd: list[float] = []
        for k in range(K):
            Sk = S[k]
            th, w = self._th0_l[k], 0.0
            for j in range(n):
                th += Sk[j] * q[j]
                w += Sk[j] * qd[j]
            E.append(complex(cos(th), sin(th)))
            thd.append(w)
        A = [-(thd[k] * thd[k]) * E[k] for k in range(K)]
        # core[k][l] = Re(conj(E_k) W_kl E_l) (+ jyy on the diagonal); bias in angle space.
        core = [[0.0] * K for _ in range(K)]
        gen = [0.0] * K
        for k in range(K):
            Wk, Ek_c = W[k], E[k].conjugate()
            acc = self._gmGc_l[k]
            for m in range(K):
                acc += Wk[m] * A[m]
                core[k][m] = (Ek_c * Wk[m] * E[m]).real
            core[k][k] += self._jyy_l[k]
            gen[k] = (Ek_c * -1j * acc).real
        M = [[0.0] * n for _ in range(n)]
        bias = [0.0] * n
        for j in range(n):
            bj = 0.0
            for k in range(K):
                bj += S[k][j] * gen[k]
            bias[j] = bj
            for m in range(j, n):
                acc = 0.0
                for k in range(K):
                    Skj, ck = S[k][j], core[k]
                    if Skj != 0.0:
                        for l in range(K):
                            acc += Skj * ck[l] * S[l][m]
                M[j][m] = M[m][j] = acc
        return M, bias

    def mass_matrix(self, q: Array) -> Array:
        """Mass matrix ``(N, n, n)`` without the reflected rotor inertia."""
        _, E = self._angles(q)
        core = np.conj(E)[:, :, None] * self.W * E[:, None, :]  # (N, K, K)
        M = np.real(np.einsum("kj,nkl,lm->njm", self.S, core, self.S))
        return M + self.S.T @ (self.jyy[:, None] * self.S)

    def gravity(self, q: Array) -> Array:
        """Gravity torque ``(N, n)`` N*m."""
        _, E = self._angles(q)
        return np.real((np.conj(1j * E) * (1j * self.g * self.mGc)) @ self.S)


def identify_planar(robot: Robot, L: Lumped, *, tol: float = 1e-10) -> dict[str, np.ndarray] | None:
    """Identify the planar form from frame_motion; None if the frames do not have it."""
    if robot.is_spatial:
        return None
    n = robot.n_joints
    rng = np.random.default_rng(12345)
    lim = robot.q_limits_rad
    Qp = rng.uniform(lim[:, 0], lim[:, 1], size=(8, n))
    eye = np.broadcast_to(np.eye(n), (8, n, n))
    fm = frame_motion(robot, np.broadcast_to(Qp[:, None, :], eye.shape), eye)
    S_f, th0_f = [], []
    for f in L.frames:
        w = fm[f].w  # (P, n, 3) for qd = e_j
        R = fm[f].R[:, 0]
        if np.abs(w[..., [0, 2]]).max() > tol or np.ptp(w[..., 1], axis=0).max() > tol:
            return None
        s = -w[0, :, 1]  # w = -phi_dot y
        phi = np.arctan2(R[:, 2, 0], R[:, 0, 0])
        th0 = np.angle(np.exp(1j * (phi - Qp @ s)))
        if np.abs(np.exp(1j * th0) - np.exp(1j * th0[0])).max() > tol or (
            np.abs(R[:, 1, 1] - 1.0).max() > tol
        ):
            return None
        S_f.append(s)
        th0_f.append(float(th0[0]))
    angles: list[tuple[Array, float]] = []
    k_f = []
    for s, t0 in zip(S_f, th0_f, strict=True):
        for k, (sk, tk) in enumerate(angles):
            if np.allclose(sk, s, atol=tol) and abs(np.exp(1j * tk) - np.exp(1j * t0)) < tol:
                k_f.append(k)
                break
        else:
            angles.append((s, t0))
            k_f.append(len(angles) - 1)
    S = np.array([a[0] for a in angles])
    theta0 = np.array([a[1] for a in angles])
    E = np.exp(1j * (theta0 + Qp @ S.T))  # (P, K)
    basis = np.concatenate([np.ones((len(Qp), 1)), E], axis=1)
    c0, y = np.zeros(len(L.frames), dtype=complex), np.zeros(len(L.frames))
    Gamma = np.zeros((len(L.frames), len(angles)), dtype=complex)
    for i, f in enumerate(L.frames):
        r = fm[f].p[:, 0] + mv(fm[f].R[:, 0], L.com[i])
        z = r[:, 0] + 1j * r[:, 2]
        coef, *_ = np.linalg.lstsq(basis, z, rcond=None)
        if np.abs(basis @ coef - z).max() > tol or np.ptp(r[:, 1]) > tol:
            return None
        c0[i], Gamma[i], y[i] = coef[0], coef[1:], r[0, 1]
    return {"theta0": theta0, "S": S, "c0": c0, "Gamma": Gamma, "y": y, "k_f": np.array(k_f)}
