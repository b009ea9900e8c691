"""``fastslam1`` and ``fastslam2``: Rao-Blackwellised particle-filter SLAM (FastSLAM 1.0 / 2.0).

Each of the M particles carries a pose hypothesis and its own map of independent 2×2 landmark
EKFs (conditioned on the particle's path, the landmarks are independent). The maps live in
shared copy-on-write blocks (:mod:`submap_slam.particle_map`), so resampling copies block
tables, not maps. Everything per step is vectorised over the particles.

One step, for every particle at once:

1. **Proposal.** FastSLAM 1.0 samples the motion model: ``x⁺ = x ⊕ (δ ⊕ ξ)``, ``ξ ~ N(0, Σ_δ)``
   with ``(δ, Σ_δ) = motion.relative_motion(u, dt, Q)`` (the linearised control noise in the body
   frame). FastSLAM 2.0 starts from the same Gaussian, ``N(x ⊕ δ, A Σ_δ Aᵀ)`` with
   ``A = diag(R(θ⁺), 1)``, conditions it on the scan's detections one after another (an EKF
   update of the pose with ``L = H_x Σ H_xᵀ + H_l P H_lᵀ + R``), and samples the result.
2. **Association, per particle** (``nn``): each detection goes to the landmark of highest
   likelihood ``N(z; ẑ, L)`` among the particle's landmarks near it, unless a new landmark is
   likelier. The new-landmark likelihood comes from the sensor model: a new landmark is taken
   to be uniform over the sensor's field of view (area ``A_fov``: ``fov/2·(r_max² − r_min²)``,
   ``π r_max²`` for the Cartesian sensor), so its measurement density is
   ``p_new(z) = |det ∂g/∂z| / A_fov`` (``g`` the sensor's inverse model; ``= r / A_fov`` for range
   and bearing). A landmark is matched at most once per scan. ``known`` uses the dataset ids.
3. **Weights**, in log space: ``log w += Σ_detections log N(z; ẑ, L)`` (``log p_new`` for a new
   landmark), normalised by log-sum-exp. FastSLAM 2.0's sequential ``L`` makes the sum the
   (linearised) likelihood of the whole scan under the motion prior.
4. **Landmark EKFs** of the matched landmarks are updated at the sampled pose (Joseph form);
   new landmarks are initialised by the inverse model, ``P = G_z R G_zᵀ``.
5. **Existence** (``nn``): a landmark counts the scans that saw it (``hits``) and those that
   predicted it in view (``sensor.in_view``) at the sampled pose and did not (``misses``); a
   tentative one (fewer than ``confirm_after`` hits) is pruned when ``misses > hits`` (negative
   evidence). Confirmed landmarks are kept: where the sensor model's view is wider than the real
   sensor's (the I-SLSJF logs' ``max_range`` is their largest range), pruning them too removed
   22 of the 28 real landmarks of the 535-step world.
6. **Resampling**, systematic (low variance), when ``N_eff = 1/Σ w²`` falls below
   ``resample_threshold · M``.

Random numbers: step ``k`` draws from ``numpy.random.default_rng([seed, k])`` (the particles'
start from ``[seed, 0]``), the same draws whatever the data, so a fixed ``seed`` gives the same
run and one detection more or fewer does not change every later draw.

Result: the map is the final highest-weight particle's (landmarks seen ``confirm_after`` times in
``nn`` mode), with its landmark EKF covariances. The trajectory is that particle's path (its
ancestors' poses, ``estimate="best"``) or the weighted particle mean at each step
(``estimate="mean"``); the pose covariance is in both cases the weighted spread of the particle
set about its mean at that step (the filter's marginal). ``current_pose`` is the weighted mean
and spread. The labels of the detections are those of the particle whose path is returned.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.special import logsumexp

from ..geometry import compose, transform_points, wrap_angle
from ..particle_map import ParticleMaps
from ..stream import Step
from .base import Estimator, LandmarkMap
from .registry import register

__all__ = [
    "FastSLAM1Estimator",
    "FastSLAM2Estimator",
    "FastSLAMAssociationConfig",
    "FastSLAMConfig",
    "new_landmark_log_density",
    "systematic_resample",
]

_LOG_2PI = math.log(2.0 * math.pi)
_ORIGIN = np.zeros(3)


class FastSLAMAssociationConfig(BaseModel):
    """Association of FastSLAM: ``nn``, per-particle maximum likelihood against a new landmark
    (the name the other methods use for their nearest-neighbour mode), or ``known`` (ids)."""

    model_config = ConfigDict(extra="forbid")
    mode: Literal["known", "nn"] = "nn"


class FastSLAMConfig(BaseModel):
    """Configuration of ``fastslam1`` / ``fastslam2``.

    Attributes:
        particles: M. 30 by default, to keep a step a few milliseconds; the toolbox's FastSLAM
            and the benchmarks (``benchmarks/fastslam.py``) use 100.
        association: ``nn`` (per-particle maximum likelihood) or ``known``.
        resample_threshold: resample when ``N_eff < resample_threshold · M`` (0.5, the toolbox's
            and Montemerlo's choice; 1: every step; 0: never).
        confirm_after: ``nn``: scans that must have seen a landmark for it to be in the map and
            to be safe from pruning.
        search_margin: m, landmarks up to ``max_range + search_margin`` from a particle are
            association candidates (the block boxes are tested against it).
        block_size: landmarks per shared storage block.
        estimate: ``best``: the final best particle's path; ``mean``: the weighted mean per step.
        seed: random seed.
    """

    model_config = ConfigDict(extra="forbid")

    particles: int = Field(30, ge=1)
    association: FastSLAMAssociationConfig = Field(default_factory=FastSLAMAssociationConfig)
    resample_threshold: float = Field(0.5, ge=0.0, le=1.0)
    confirm_after: int = Field(2, ge=1)
    search_margin: float = Field(5.0, ge=0.0)
    block_size: int = Field(16, ge=1)
    estimate: Literal["best", "mean"] = "best"
    seed: int = Field(0, ge=0)


# --------------------------------------------------------------------------- vectorised helpers


def _sqrt_psd(S: np.ndarray) -> np.ndarray:
    """A square root ``F`` with ``F Fᵀ = S`` of symmetric PSD ``(..., n, n)`` (works when singular)."""
    lam, V = np.linalg.eigh(0.5 * (S + np.swapaxes(S, -1, -2)))
    return V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]


def _mm(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A @ B`` over stacks of small matrices: a sum over the inner dimension, which numpy does
    several times faster than ``matmul`` on millions of 2×2 and 2×3 blocks."""
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out += A[..., :, k, None] * B[..., None, k, :]
    return out


def _sandwich(H: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``H P Hᵀ`` ``(..., 2, 2)`` for ``H (..., 2, n)`` and symmetric ``P (..., n, n)``."""
    HP = _mm(H, P)
    out = np.empty(HP.shape[:-1] + (2,))
    a, b = HP[..., 0, 0] * H[..., 0, 0], HP[..., 1, 0] * H[..., 1, 0]
    c = HP[..., 0, 0] * H[..., 1, 0]
    for k in range(1, H.shape[-1]):
        a = a + HP[..., 0, k] * H[..., 0, k]
        b = b + HP[..., 1, k] * H[..., 1, k]
        c = c + HP[..., 0, k] * H[..., 1, k]
    out[..., 0, 0], out[..., 1, 1], out[..., 0, 1], out[..., 1, 0] = a, b, c, c
    return out


def _inv2(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse and log-determinant of 2×2 matrices ``(..., 2, 2)``."""
    a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    det = a * d - b * c
    inv = np.empty_like(A)
    inv[..., 0, 0], inv[..., 0, 1], inv[..., 1, 0], inv[..., 1, 1] = d / det, -b / det, -c / det, a / det
    return inv, np.log(det)


def _quad(nu: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``νᵀ A ν`` ``(...)`` for ``ν (..., 2)`` and ``A (..., 2, 2)``."""
    n0, n1 = nu[..., 0], nu[..., 1]
    return n0 * n0 * A[..., 0, 0] + n0 * n1 * (A[..., 0, 1] + A[..., 1, 0]) + n1 * n1 * A[..., 1, 1]


def _mv(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``A v`` ``(..., n)`` for ``A (..., n, k)`` and ``v (..., k)``."""
    return (A * v[..., None, :]).sum(-1)


def _rot(theta: np.ndarray) -> np.ndarray:
    """``R(θ)`` ``(..., 2, 2)``."""
    c, s = np.cos(theta), np.sin(theta)
    out = np.empty(np.shape(theta) + (2, 2))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    return out


def _predict(sensor, pose: np.ndarray, landmarks: np.ndarray):
    """Predicted measurements of ``landmarks (P, C, 2)`` from poses ``(P, 3)`` and the Jacobians.

    The sensor model is evaluated at the origin on the landmarks in each robot frame and the
    Jacobians rotated back to the world: ``H_l = H_body R(θ)ᵀ``, ``∂h/∂p = −H_l``,
    ``∂h/∂θ = H_body [b_y, −b_x]`` (``b`` the landmark in the robot frame).

    Returns:
        ``ẑ (P, C, 2)``, ``H_l (P, C, 2, 2)``, ``H_x (P, C, 2, 3)``.
    """
    P, C = landmarks.shape[:2]
    c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
    dx, dy = landmarks[..., 0] - pose[:, None, 0], landmarks[..., 1] - pose[:, None, 1]
    body = np.empty((P, C, 2))
    body[..., 0], body[..., 1] = c * dx + s * dy, -s * dx + c * dy
    flat = body.reshape(-1, 2)
    z_hat = sensor.observe(_ORIGIN, flat).reshape(P, C, 2)
    _, H_body = sensor.jacobians(_ORIGIN, flat)
    H_body = H_body.reshape(P, C, 2, 2)
    c, s = c[..., None], s[..., None]
    H_x = np.empty((P, C, 2, 3))
    H_l = H_x[..., :2]
    H_l[..., 0] = H_body[..., 0] * c - H_body[..., 1] * s
    H_l[..., 1] = H_body[..., 0] * s + H_body[..., 1] * c
    H_x[..., 2] = H_body[..., 0] * body[..., 1, None] - H_body[..., 1] * body[..., 0, None]
    H_l = H_l.copy()
    H_x[..., :2] = -H_l
    return z_hat, H_l, H_x


def _view_area(sensor) -> float:
    """m², the area of the sensor's field of view (a disc or an annular sector)."""
    fov = getattr(sensor, "field_of_view", 2.0 * math.pi)
    r_min = getattr(sensor, "min_range", 0.0)
    return 0.5 * fov * (sensor.max_range**2 - r_min**2)


def new_landmark_log_density(sensor, z: np.ndarray) -> np.ndarray:
    """``log p_new(z)`` ``(k,)`` of measurements ``(k, 2)``: the measurement density of a landmark
    uniform over the sensor's field of view, ``|det ∂g/∂z| / A_fov`` (see the module docstring)."""
    _, G_z = sensor.inverse_jacobians(_ORIGIN, z)
    return np.log(np.abs(np.linalg.det(G_z))) - math.log(_view_area(sensor))


def systematic_resample(weights: np.ndarray, u: float) -> np.ndarray:
    """Systematic (low-variance) resampling: indices ``(M,)`` of the particles drawn at the M
    evenly spaced points ``(u + i)/M`` of the weights' cumulative sum (``u`` uniform in [0, 1))."""
    M = len(weights)
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0
    return np.searchsorted(cumulative, (u + np.arange(M)) / M, side="right").clip(0, M - 1)


def _spread(x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean ``(3,)`` (circular for θ) and covariance ``(3, 3)`` of poses ``x (M, 3)``."""
    mean = np.array([w @ x[:, 0], w @ x[:, 1], math.atan2(w @ np.sin(x[:, 2]), w @ np.cos(x[:, 2]))])
    d = x - mean
    d[:, 2] = wrap_angle(d[:, 2])
    cov = (d * w[:, None]).T @ d
    return mean, 0.5 * (cov + cov.T)


# --------------------------------------------------------------------------- the filter


class _FastSLAM(Estimator):
    """FastSLAM, with the proposal chosen by the subclass (``refine_proposal``)."""

    calibrated_covariance = False  # the particle spread (docs/fastslam.md): optimistic on long runs

    Config = FastSLAMConfig
    association_path = ("association",)
    refine_proposal: ClassVar[bool]

    def __init__(self, setup, config=None):
        super().__init__(setup, config)
        cfg = self.config
        M = cfg.particles
        rng = np.random.default_rng([cfg.seed, 0])
        F = _sqrt_psd(np.asarray(setup.initial_cov, dtype=float))
        self.x = np.asarray(setup.initial_pose, dtype=float) + rng.standard_normal((M, 3)) @ F.T
        self.x[:, 2] = wrap_angle(self.x[:, 2])
        self.logw = np.full(M, -math.log(M))
        self.maps = ParticleMaps(M, cfg.block_size)
        self._k = 0
        self._slot_of: dict[int, int] = {}  # known mode: landmark id -> slot (the same in every particle)
        self._next_label = 0
        self._means = [np.asarray(setup.initial_pose, dtype=float)]
        self._covs = [np.asarray(setup.initial_cov, dtype=float)]
        self._history: list[tuple[np.ndarray, np.ndarray | None]] = []  # per step: poses (M, 3), ancestors
        self._scan_labels: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # step, obs, valid idx, (M, J)
        self._n_obs: list[int] = []
        self.n_eff: list[float] = []
        self.counts = {"resamples": 0, "births": 0, "pruned": 0}
        self._best = 0  # the highest-weight particle of the last step, before its resampling
        self._final: tuple[np.ndarray, np.ndarray, int] | None = None

    @property
    def sees_landmark_ids(self) -> bool:
        return self.association_mode == "known"

    # ------------------------------------------------------------------ one step

    def process(self, step: Step) -> np.ndarray:
        self._k += 1
        M = self.config.particles
        rng = np.random.default_rng([self.config.seed, self._k])
        eps = rng.standard_normal((M, 3))
        u_resample = rng.random()
        motion = self.setup.motion
        Q = step.control_cov if step.control_cov is not None else motion.noise_cov(step.control, step.dt)
        delta, S = motion.relative_motion(step.control, step.dt, Q)
        labels = np.full(len(step.observations), -1, dtype=np.int64)
        idx, z, ids = self._valid(step)
        if len(z) and self.refine_proposal:
            mean = compose(self.x, delta)
            A = np.zeros((M, 3, 3))
            A[:, :2, :2] = _rot(mean[:, 2])
            A[:, 2, 2] = 1.0
            self.x, scan = self._observe(z, ids, mean, A @ S @ np.swapaxes(A, 1, 2), eps)
        else:
            self.x = compose(self.x, compose(delta, eps @ _sqrt_psd(S).T))
            scan = self._observe(z, ids, self.x, None, eps)[1] if len(z) else None
        w = np.exp(self.logw)
        mean, cov = _spread(self.x, w)
        self._means.append(mean)
        self._covs.append(cov)
        best = self._best = int(np.argmax(self.logw))
        if scan is not None:
            labels[idx] = scan[best]
            self._scan_labels.append((self._k - 1, len(step.observations), idx, scan))
        n_eff = 1.0 / float(w @ w)
        self.n_eff.append(n_eff)
        ancestors = None
        if n_eff < self.config.resample_threshold * M:
            ancestors = systematic_resample(w, u_resample)
            self.maps.resample(ancestors)
            self.logw = np.full(M, -math.log(M))
            self.counts["resamples"] += 1
        self._history.append((self.x, ancestors))
        if ancestors is not None:
            self.x = self.x[ancestors]
        self._n_obs.append(len(step.observations))
        return labels

    def _candidates(self, ids: np.ndarray, pose: np.ndarray):
        """Association candidates: ``rows, slots, valid (M, C)`` and, in known mode, the column
        of each detection's landmark (−1: a new landmark, −2: rejected)."""
        M = self.config.particles
        if self.association_mode == "known":
            existing = sorted({self._slot_of[i] for i in ids.tolist() if i in self._slot_of})
            column = {s: c for c, s in enumerate(existing)}
            det_col, born = np.full(len(ids), -2), set()
            for j, i in enumerate(ids.tolist()):
                if i < 0 or i in born:
                    continue  # clutter, or a second detection of a landmark born in this scan
                if i in self._slot_of:
                    det_col[j] = column[self._slot_of[i]]
                else:
                    det_col[j] = -1
                    born.add(i)
            slots = np.broadcast_to(np.array(existing, dtype=np.int64), (M, len(existing)))
            valid = np.ones(slots.shape, dtype=bool)
        else:
            slots, valid = self.maps.near(pose[:, :2], self.setup.sensor.max_range + self.config.search_margin)
            det_col = None
        rows = np.broadcast_to(np.arange(M)[:, None], slots.shape)
        return rows, slots, valid, det_col

    def _observe(self, z, ids, pose, Sigma, eps):
        """Associate, weight, update and extend the maps with one scan ``z (J, 2)``.

        ``pose (M, 3)``: the sampled poses (1.0, ``Sigma`` None) or the proposal's mean, with
        covariance ``Sigma (M, 3, 3)`` (2.0), refined here and sampled with ``eps (M, 3)``.
        Returns the poses ``(M, 3)`` and the label of every detection per particle ``(M, J)``.
        """
        sensor, R = self.setup.sensor, self.setup.sensor.R
        M, J = self.config.particles, len(z)
        rows, slots, valid, det_col = self._candidates(ids, pose)
        f = self.maps.get(rows.ravel(), slots.ravel())
        C = slots.shape[1]
        lm = f["mean"].reshape(M, C, 2)
        P = f["cov"].reshape(M, C, 2, 2)
        used = np.zeros((M, C), dtype=bool)
        match = np.full((J, M), -2, dtype=np.int64)  # column matched, −1 new landmark, −2 none
        log_new = new_landmark_log_density(sensor, z)
        ar = np.arange(M)
        if Sigma is None:  # 1.0: the pose is fixed during the scan, every likelihood at once
            z_hat, H_l, _ = _predict(sensor, pose, lm)
            L_inv, logdet = _inv2(_sandwich(H_l, P) + R)
            nu_all = sensor.residual(z[:, None, None, :], z_hat)  # (J, M, C, 2)
            ll_all = -0.5 * _quad(nu_all, L_inv) - 0.5 * logdet - _LOG_2PI
        for j in range(J):
            if Sigma is None:
                ll = ll_all[j]
            else:  # 2.0: linearise at the proposal's mean, refined by the detections before
                z_hat, H_l, H_x = _predict(sensor, pose, lm)
                L_inv, logdet = _inv2(_sandwich(H_l, P) + _sandwich(H_x, Sigma[:, None]) + R)
                nu = sensor.residual(z[j], z_hat)
                ll = -0.5 * _quad(nu, L_inv) - 0.5 * logdet - _LOG_2PI
            if det_col is None:
                ll = np.where(valid & ~used, ll, -np.inf)
                col = np.argmax(ll, axis=1) if C else np.zeros(M, dtype=np.int64)
                best = ll[ar, col] if C else np.full(M, -np.inf)
                new = best < log_new[j]
            elif det_col[j] == -2:
                continue
            elif det_col[j] == -1:
                col, best, new = np.zeros(M, dtype=np.int64), np.full(M, -np.inf), np.ones(M, dtype=bool)
            else:
                col = np.full(M, det_col[j])
                best, new = ll[ar, col], used[ar, col]  # a landmark detected twice: the second is dropped
                if new.all():
                    continue
            m = np.flatnonzero(~new)
            c = col[m]
            used[m, c] = True
            match[j, m] = c
            self.logw[m] += best[m]
            if det_col is None or det_col[j] == -1:
                match[j, new] = -1
                self.logw[new] += log_new[j]
            if Sigma is not None and len(m):  # condition the pose proposal on the detection
                Hx, Sm = H_x[m, c], Sigma[m]
                K = _mm(_mm(Sm, np.swapaxes(Hx, -1, -2)), L_inv[m, c])
                pose = pose.copy()
                pose[m] += _mv(K, nu[m, c])
                pose[m, 2] = wrap_angle(pose[m, 2])
                Sigma = Sigma.copy()
                Sn = Sm - _mm(K, _mm(Hx, Sm))
                Sigma[m] = 0.5 * (Sn + np.swapaxes(Sn, -1, -2))
        self.logw -= logsumexp(self.logw)
        if Sigma is not None:
            pose = pose + _mv(_sqrt_psd(Sigma), eps)
            pose[:, 2] = wrap_angle(pose[:, 2])
        scan = np.full((M, J), -1, dtype=np.int64)
        self._update_landmarks(z, pose, lm, P, match)
        jm, mm = np.nonzero(match >= 0)
        scan[mm, jm] = f["label"].reshape(M, C)[mm, match[jm, mm]]
        self._write_back(pose, rows, slots, valid, lm, P, f, used)
        self._add_landmarks(z, ids, pose, match, scan)
        return pose, scan

    def _update_landmarks(self, z, pose, lm, P, match) -> None:
        """EKF update of every matched landmark (in ``lm``, ``P``) at the sampled ``pose``."""
        jm, mm = np.nonzero(match >= 0)
        if len(jm) == 0:
            return
        sensor = self.setup.sensor
        cc = match[jm, mm]
        z_hat, H_l, _ = _predict(sensor, pose[mm], lm[mm, cc][:, None])
        H = H_l[:, 0]
        Pl = P[mm, cc]
        Z_inv, _ = _inv2(_sandwich(H, Pl) + sensor.R)
        K = _mm(_mm(Pl, np.swapaxes(H, -1, -2)), Z_inv)
        nu = sensor.residual(z[jm], z_hat[:, 0])
        lm[mm, cc] += _mv(K, nu)
        IKH = np.eye(2) - _mm(K, H)
        P[mm, cc] = _sandwich(IKH, Pl) + _sandwich(K, np.broadcast_to(sensor.R, Pl.shape))  # Joseph form

    def _write_back(self, pose, rows, slots, valid, lm, P, f, used) -> None:
        """Store the updated landmarks and, in ``nn`` mode, the existence counts (negative
        evidence for candidates predicted in view and not seen; pruning)."""
        M, C = slots.shape
        hits = f["hits"].reshape(M, C) + used
        misses = f["misses"].reshape(M, C)
        changed = used.copy()
        if self.association_mode != "known" and C:
            z_hat, _, _ = _predict(self.setup.sensor, pose, lm)
            missed = valid & ~used & self.setup.sensor.in_view(z_hat.reshape(-1, 2)).reshape(M, C)
            misses = misses + missed
            changed |= missed
        alive = (misses <= hits) | (hits >= self.config.confirm_after)  # only tentative landmarks are pruned
        self.counts["pruned"] += int(np.count_nonzero(changed & ~alive))
        self.maps.set(rows[changed], slots[changed], mean=lm[changed], cov=P[changed], hits=hits[changed],
                      misses=misses[changed], alive=alive[changed])

    def _add_landmarks(self, z, ids, pose, match, scan) -> None:
        """Initialise a landmark for every (detection, particle) marked new, labelled by the id
        (known) or by one fresh label per detection (the same in every particle that makes it)."""
        sensor = self.setup.sensor
        for j in np.flatnonzero((match == -1).any(axis=1)):
            m = np.flatnonzero(match[j] == -1)
            body = sensor.inverse(_ORIGIN, z[j : j + 1])
            xy = transform_points(pose[m], np.broadcast_to(body, (len(m), 2)))
            _, G_body = sensor.inverse_jacobians(_ORIGIN, z[j : j + 1])
            G = _mm(_rot(pose[m, 2]), np.broadcast_to(G_body[0], (len(m), 2, 2)))
            cov = _sandwich(G, np.broadcast_to(sensor.R, (len(m), 2, 2)))
            if self.association_mode == "known":
                label = int(ids[j])
            else:
                label, self._next_label = self._next_label, self._next_label + 1
            slots = self.maps.append(m, xy, cov, np.full(len(m), label))
            if self.association_mode == "known":
                self._slot_of[label] = int(slots[0])
            scan[m, j] = label
            self.counts["births"] += len(m)

    # ------------------------------------------------------------------ results

    def current_pose(self):
        return self._means[-1].copy(), self._covs[-1].copy()

    def finalize(self) -> None:
        """Trace the final best particle's ancestry: its path and the steps' lineage indices."""
        K = len(self._history)
        lineage = np.zeros(K, dtype=np.int64)
        path = np.empty((K + 1, 3))
        path[0] = self._means[0]
        if K == 0:
            self._final = (path, lineage, 0)
            return
        i = self._best
        anc_last = self._history[-1][1]
        # systematic resampling keeps a particle of weight ≥ 1/M, so the best one survives
        final_particle = i if anc_last is None else int(np.flatnonzero(anc_last == i)[0])
        for k in range(K - 1, -1, -1):
            x, _ = self._history[k]
            lineage[k] = i
            path[k + 1] = x[i]
            if k > 0:
                anc = self._history[k - 1][1]
                if anc is not None:
                    i = int(anc[i])
        self._final = (path, lineage, final_particle)

    def _finalized(self) -> tuple[np.ndarray, np.ndarray, int]:
        if self._final is None:
            self.finalize()
        return self._final

    def trajectory(self):
        path, _, _ = self._finalized()
        poses = path if self.config.estimate == "best" else np.array(self._means)
        return poses.copy(), np.array(self._covs)

    def landmark_map(self) -> LandmarkMap:
        _, _, particle = self._finalized()
        lm = self.maps.landmarks_of(particle)
        if self.association_mode != "known":
            keep = lm["hits"] >= self.config.confirm_after
            lm = {name: value[keep] for name, value in lm.items()}
        cov = 0.5 * (lm["cov"] + np.swapaxes(lm["cov"], -1, -2))
        return LandmarkMap(lm["label"].astype(np.int64), lm["mean"].copy(), cov)

    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        """The labels the returned path's particle gave each detection; −1 for landmarks not in
        the returned map (pruned or unconfirmed)."""
        _, lineage, _ = self._finalized()
        offsets = np.concatenate([[0], np.cumsum(self._n_obs)])
        out = np.full(len(labels), -1, dtype=np.int64)
        for k, _, idx, scan in self._scan_labels:
            out[offsets[k] + idx] = scan[lineage[k]]
        out[~np.isin(out, self.landmark_map().labels)] = -1
        return out

    def diagnostics(self) -> dict[str, Any]:
        d = super().diagnostics()
        d.update(self.counts)
        d["n_eff"] = np.array(self.n_eff)
        d["particles"] = self.config.particles
        d["blocks_in_use"] = self.maps.blocks_in_use
        d["block_copies"] = self.maps.block_copies
        d["landmark_count"] = len(self.landmark_map())
        return d


@register
class FastSLAM1Estimator(_FastSLAM):
    """FastSLAM 1.0 (Montemerlo et al. 2002): poses sampled from the motion model."""

    name = "fastslam1"
    refine_proposal = False


@register
class FastSLAM2Estimator(_FastSLAM):
    """FastSLAM 2.0 (Montemerlo et al. 2003): poses sampled from the proposal conditioned on the
    scan's detections."""

    name = "fastslam2"
    refine_proposal = True
