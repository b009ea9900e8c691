"""Motion models and the range-bearing observation model, with their Jacobians.

Conventions: a pose is ``[x, y, θ]`` (m, m, rad) in the frame the filter estimates in;
``Q`` is always the covariance of the control noise, ``R`` of the measurement noise.
A motion model maps ``(pose, u, dt)`` to the next pose and gives ``G = ∂f/∂pose`` (3×3)
and ``V = ∂f/∂u`` (3×q), so the propagated pose covariance is ``G P Gᵀ + V Q Vᵀ``.

Why one module of this size: each model is a few short functions with their Jacobians; they
share the conventions above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from . import kernels
from .geometry import wrap_angle

__all__ = [
    "MotionModel",
    "UnicycleModel",
    "TurnThenMoveModel",
    "CarModel",
    "AckermannLaserModel",
    "OdometryModel",
    "RangeBearingSensor",
    "CartesianSensor",
    "ObservationModel",
]


def _require_positive(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{owner}.{name} must be a positive finite number, got {value!r}")


def _require_nonnegative(owner: str, **values: float) -> None:
    for name, value in values.items():
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(f"{owner}.{name} must be a non-negative finite number, got {value!r}")


_EYE2 = np.eye(2)
_EYE2.flags.writeable = False
_ORIGIN = np.zeros(3)
_ORIGIN.flags.writeable = False
_BEARING_HEADING = np.array([0.0, -1.0])  # ∂[r, β]/∂θ of a range-bearing measurement
_BEARING_HEADING.flags.writeable = False


def _floats(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array (itself when it is one already: the compiled
    kernels then see one array type)."""
    return np.ascontiguousarray(a, dtype=float)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class MotionModel:
    """Interface of a motion model; ``control_dim`` is ``q``."""

    control_dim: int
    control_names: tuple[str, ...]

    def predict(self, pose: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """Next pose ``(3,)`` from ``pose (3,)``, control ``u (q,)`` over ``dt`` seconds."""
        raise NotImplementedError

    def jacobians(self, pose: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``(G (3, 3), V (3, q))`` at the linearisation point."""
        raise NotImplementedError

    def propagate(self, pose: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(next pose (3,), G (3, 3), V (3, q))``: :meth:`predict` and :meth:`jacobians` in one
        call (models override it to share the arithmetic: a filter step calls both)."""
        return self.predict(pose, u, dt), *self.jacobians(pose, u, dt)

    @property
    def control_sigmas(self) -> tuple[float, ...]:
        """Standard deviations ``(q,)`` of independent control noise, the same at every step
        (models whose noise is of that kind; others override :meth:`noise_cov`)."""
        raise NotImplementedError

    def noise_cov(self, u: np.ndarray, dt: float) -> np.ndarray:
        """``Q (q, q)``: covariance of the control noise for one step; by default
        ``diag(control_sigmas²)``, computed once (read-only)."""
        return self._constant_noise_cov

    @cached_property
    def _constant_noise_cov(self) -> np.ndarray:
        return _read_only(np.diag([sigma**2 for sigma in self.control_sigmas]))

    def relative_motion(self, u: np.ndarray, dt: float, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The step as a relative pose ``δ`` in the body frame, and its ``(3, 3)`` covariance.

        Every model here is invariant to where the robot is (``f(x, u) = x ⊕ δ(u)``), so a step
        is a between-pose measurement. The covariance is that of the tangent perturbation ``ξ``
        in ``δ_noisy = δ ⊕ ξ`` (GTSAM's convention for ``BetweenFactorPose2``):
        ``Σ = M V Q Vᵀ Mᵀ`` with ``V`` taken at the origin and ``M = diag(R(δθ)ᵀ, 1)``.
        """
        delta, _, V = self.propagate(_ORIGIN, u, dt)
        c, s = math.cos(delta[2]), math.sin(delta[2])
        M = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        MV = M @ V
        return delta, MV @ Q @ MV.T


def _sinc_half(a: float) -> tuple[float, float]:
    """``s(a) = sin(a/2)/(a/2)`` and ``ds/da``, accurate through ``a → 0``."""
    b = 0.5 * a
    if abs(b) < 1e-4:
        return 1.0 - b * b / 6.0, 0.5 * (-b / 3.0 + b**3 / 30.0)
    s = math.sin(b) / b
    return s, 0.5 * (b * math.cos(b) - math.sin(b)) / (b * b)


@dataclass(frozen=True)
class UnicycleModel(MotionModel):
    """Velocity model ``u = [v, ω]`` (m/s, rad/s) integrated exactly along the arc.

    ``x⁺ = x + v·dt·s(ω·dt)·cos(θ + ω·dt/2)`` (and ``sin`` for ``y``), ``θ⁺ = θ + ω·dt``,
    with ``s(a) = sin(a/2)/(a/2)``: the exact circular arc, smooth through ``ω → 0``.

    Attributes:
        sigma_v: m/s, standard deviation of the measured speed.
        sigma_omega: rad/s, standard deviation of the measured turn rate.
    """

    sigma_v: float = 0.1
    sigma_omega: float = math.radians(2.0)
    control_dim: int = field(default=2, init=False)
    control_names: tuple[str, ...] = field(default=("v", "omega"), init=False)

    def __post_init__(self) -> None:
        _require_nonnegative("UnicycleModel", sigma_v=self.sigma_v, sigma_omega=self.sigma_omega)

    def predict(self, pose, u, dt):
        return self.propagate(pose, u, dt)[0]

    def jacobians(self, pose, u, dt):
        return self.propagate(pose, u, dt)[1:]

    def propagate(self, pose, u, dt):
        x, y, theta = np.asarray(pose, dtype=float).tolist()[:3]  # Python floats: cheaper scalar arithmetic
        d, a = float(u[0]) * dt, float(u[1]) * dt
        s, ds = _sinc_half(a)
        c = theta + 0.5 * a
        cc, sc = math.cos(c), math.sin(c)
        pose_next = np.array([x + d * s * cc, y + d * s * sc, wrap_angle(theta + a)])
        G = np.array([[1.0, 0.0, -d * s * sc], [0.0, 1.0, d * s * cc], [0.0, 0.0, 1.0]])
        dx_da = d * (-0.5 * sc * s + cc * ds)
        dy_da = d * (0.5 * cc * s + sc * ds)
        V = np.array([[dt * s * cc, dt * dx_da], [dt * s * sc, dt * dy_da], [0.0, dt]])
        return pose_next, G, V

    @property
    def control_sigmas(self) -> tuple[float, float]:
        return self.sigma_v, self.sigma_omega


@dataclass(frozen=True)
class TurnThenMoveModel(MotionModel):
    """Speed and turn rate ``u = [v, ω]`` (m/s, rad/s): turn by ``ω·dt`` first, then move ``v·dt``
    straight along the new heading (the I-SLSJF simulator's vehicle model).

    ``x⁺ = x + v·dt·cos(θ + ω·dt)``, ``y⁺ = y + v·dt·sin(θ + ω·dt)``, ``θ⁺ = θ + ω·dt``. In the
    body frame the step is ``δ = [v·dt·cos(ω·dt), v·dt·sin(ω·dt), ω·dt]``, whatever the pose.

    Attributes:
        sigma_v: m/s, standard deviation of the measured speed.
        sigma_omega: rad/s, standard deviation of the measured turn rate.
    """

    sigma_v: float = 0.02
    sigma_omega: float = math.radians(2.0)
    control_dim: int = field(default=2, init=False)
    control_names: tuple[str, ...] = field(default=("v", "omega"), init=False)

    def __post_init__(self) -> None:
        _require_nonnegative("TurnThenMoveModel", sigma_v=self.sigma_v, sigma_omega=self.sigma_omega)

    def predict(self, pose, u, dt):
        return self.propagate(pose, u, dt)[0]

    def jacobians(self, pose, u, dt):
        return self.propagate(pose, u, dt)[1:]

    def propagate(self, pose, u, dt):
        x, y, theta = np.asarray(pose, dtype=float).tolist()[:3]  # Python floats: cheaper scalar arithmetic
        d, c = float(u[0]) * dt, theta + float(u[1]) * dt
        cc, sc = math.cos(c), math.sin(c)
        pose_next = np.array([x + d * cc, y + d * sc, wrap_angle(c)])
        G = np.array([[1.0, 0.0, -d * sc], [0.0, 1.0, d * cc], [0.0, 0.0, 1.0]])
        V = np.array([[dt * cc, -d * dt * sc], [dt * sc, d * dt * cc], [0.0, dt]])
        return pose_next, G, V

    @property
    def control_sigmas(self) -> tuple[float, float]:
        return self.sigma_v, self.sigma_omega


@dataclass(frozen=True)
class CarModel(MotionModel):
    """The kinematic car of the classic EKF-SLAM toolbox: ``u = [V, γ]`` (m/s, steering rad).

    ``x⁺ = x + V·dt·cos(θ + γ)``, ``y⁺ = y + V·dt·sin(θ + γ)``, ``θ⁺ = θ + V·dt·sin(γ)/L``.
    The pose is the front axle's reference point as in the toolbox; no sensor offset.

    Attributes:
        wheelbase: m, ``L``.
        sigma_v: m/s, standard deviation of the measured speed.
        sigma_steer: rad, standard deviation of the measured steering angle.
    """

    wheelbase: float = 4.0
    sigma_v: float = 0.3
    sigma_steer: float = math.radians(3.0)
    control_dim: int = field(default=2, init=False)
    control_names: tuple[str, ...] = field(default=("v", "steer"), init=False)

    def __post_init__(self) -> None:
        _require_positive("CarModel", wheelbase=self.wheelbase)
        _require_nonnegative("CarModel", sigma_v=self.sigma_v, sigma_steer=self.sigma_steer)

    def predict(self, pose, u, dt):
        x, y, theta = pose
        v, g = u
        return np.array(
            [
                x + v * dt * math.cos(theta + g),
                y + v * dt * math.sin(theta + g),
                wrap_angle(theta + v * dt * math.sin(g) / self.wheelbase),
            ]
        )

    def jacobians(self, pose, u, dt):
        theta = pose[2]
        v, g = u
        c, s = math.cos(theta + g), math.sin(theta + g)
        G = np.array([[1.0, 0.0, -v * dt * s], [0.0, 1.0, v * dt * c], [0.0, 0.0, 1.0]])
        L = self.wheelbase
        V = np.array(
            [
                [dt * c, -v * dt * s],
                [dt * s, v * dt * c],
                [dt * math.sin(g) / L, v * dt * math.cos(g) / L],
            ]
        )
        return G, V

    @property
    def control_sigmas(self) -> tuple[float, float]:
        return self.sigma_v, self.sigma_steer


@dataclass(frozen=True)
class AckermannLaserModel(MotionModel):
    """The ACFR utility car of the Victoria Park and car-park logs (Guivant & Nebot), tracking the laser.

    ``u = [v_e, α]``: the speed measured by the encoder on the rear left wheel (m/s) and the
    steering angle (rad, positive turns left). The encoder wheel is ``H`` to the left of the
    rear-axle centre, so the centre moves at ``v_c = v_e / (1 − tan(α)·H/L)`` and the car turns at
    ``ω = v_c·tan(α)/L``. The pose is the laser's: ``a`` forward of the rear axle and ``b`` to its
    left, heading the car's. One Euler step of the rigid-body velocity of that point:

    ``x⁺ = x + dt·(v_c·cos θ − ω·(a·sin θ + b·cos θ))``,
    ``y⁺ = y + dt·(v_c·sin θ + ω·(a·cos θ − b·sin θ))``, ``θ⁺ = θ + dt·ω``,

    i.e. ``pose⁺ = pose ⊕ dt·[v_c − ω·b, ω·a, ω]`` in the body frame. The Euler step (heading held
    over the interval) is the classic discretisation; at the logs' 25 ms control period it moves a
    point by well under a centimetre against the exact arc.

    Attributes:
        wheelbase: m, ``L``.
        a: m, the laser ahead of the rear axle.
        b: m, the laser left of the car's centre line.
        H: m, the encoder wheel left of the centre line.
        sigma_v: m/s, standard deviation of the encoder speed.
        sigma_steer: rad, standard deviation of the steering angle.
    """

    wheelbase: float = 2.83
    a: float = 3.78
    b: float = 0.5
    H: float = 0.76
    sigma_v: float = 0.3
    sigma_steer: float = math.radians(2.0)
    control_dim: int = field(default=2, init=False)
    control_names: tuple[str, ...] = field(default=("v_encoder", "steer"), init=False)

    def __post_init__(self) -> None:
        _require_positive("AckermannLaserModel", wheelbase=self.wheelbase)
        _require_nonnegative("AckermannLaserModel", sigma_v=self.sigma_v, sigma_steer=self.sigma_steer)
        for name in ("a", "b", "H"):
            if not np.isfinite(getattr(self, name)):
                raise ValueError(f"AckermannLaserModel.{name} must be finite, got {getattr(self, name)!r}")

    def _rates(self, u) -> tuple[float, float, float, float]:
        """``(v_c, ω, tan α, 1 / (1 − tan(α)·H/L))`` of control ``u``."""
        tan_a = math.tan(u[1])
        k = 1.0 - tan_a * self.H / self.wheelbase
        if not (abs(u[1]) < 0.5 * math.pi and k > 0.0):
            raise ValueError(
                f"AckermannLaserModel: steering {u[1]!r} rad is beyond the car's geometry "
                f"(needs |α| < π/2 and tan(α)·H/L < 1)"
            )
        v_c = u[0] / k
        return v_c, v_c * tan_a / self.wheelbase, tan_a, 1.0 / k

    def predict(self, pose, u, dt):
        x, y, theta = pose
        v_c, w, _, _ = self._rates(u)
        c, s = math.cos(theta), math.sin(theta)
        a, b = self.a, self.b
        return np.array(
            [
                x + dt * (v_c * c - w * (a * s + b * c)),
                y + dt * (v_c * s + w * (a * c - b * s)),
                wrap_angle(theta + dt * w),
            ]
        )

    def jacobians(self, pose, u, dt):
        theta = pose[2]
        v_c, w, tan_a, inv_k = self._rates(u)
        c, s = math.cos(theta), math.sin(theta)
        a, b, L = self.a, self.b, self.wheelbase
        G = np.array(
            [
                [1.0, 0.0, -dt * (v_c * s + w * (a * c - b * s))],
                [0.0, 1.0, dt * (v_c * c - w * (a * s + b * c))],
                [0.0, 0.0, 1.0],
            ]
        )
        sec2 = 1.0 + tan_a * tan_a
        dvc = np.array([inv_k, v_c * inv_k * sec2 * self.H / L])  # ∂v_c/∂[v_e, α]
        dw = (dvc * tan_a + np.array([0.0, v_c * sec2])) / L  # ∂ω/∂[v_e, α]
        V = dt * np.vstack([dvc * c - dw * (a * s + b * c), dvc * s + dw * (a * c - b * s), dw])
        return G, V

    @property
    def control_sigmas(self) -> tuple[float, float]:
        return self.sigma_v, self.sigma_steer


@dataclass(frozen=True)
class OdometryModel(MotionModel):
    """Relative-pose odometry ``u = [dx, dy, dθ]`` in the body frame: ``pose⁺ = pose ⊕ u``.

    Attributes:
        default_cov: ``(3, 3)`` covariance of ``u`` used when a step carries none.
    """

    default_cov: np.ndarray = field(default_factory=lambda: np.diag([0.05**2, 0.05**2, 0.01**2]))
    control_dim: int = field(default=3, init=False)
    control_names: tuple[str, ...] = field(default=("dx", "dy", "dtheta"), init=False)

    def __post_init__(self) -> None:
        cov = np.asarray(self.default_cov, dtype=float)
        if cov.shape != (3, 3) or not np.allclose(cov, cov.T) or np.linalg.eigvalsh(cov).min() < 0:
            raise ValueError("OdometryModel.default_cov must be a symmetric positive semi-definite 3×3 matrix")

    def predict(self, pose, u, dt):
        x, y, theta = pose
        c, s = math.cos(theta), math.sin(theta)
        return np.array([x + c * u[0] - s * u[1], y + s * u[0] + c * u[1], wrap_angle(theta + u[2])])

    def jacobians(self, pose, u, dt):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        G = np.array([[1.0, 0.0, -s * u[0] - c * u[1]], [0.0, 1.0, c * u[0] - s * u[1]], [0.0, 0.0, 1.0]])
        V = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return G, V

    def noise_cov(self, u, dt):
        return np.asarray(self.default_cov, dtype=float)


@dataclass(frozen=True)
class RangeBearingSensor:
    """Range-bearing sensor at the robot pose: ``z = [r, β]`` with ``β`` relative to the heading.

    Attributes:
        sigma_range: m.
        sigma_bearing: rad.
        max_range: m, detections beyond it do not happen (simulator) / are not expected.
        min_range: m.
        field_of_view: rad, full opening angle centred on the heading (``2π``: all round).
    """

    sigma_range: float = 0.1
    sigma_bearing: float = math.radians(1.0)
    max_range: float = 30.0
    min_range: float = 0.0
    field_of_view: float = 2.0 * math.pi

    def __post_init__(self) -> None:
        _require_positive(
            "RangeBearingSensor",
            sigma_range=self.sigma_range,
            sigma_bearing=self.sigma_bearing,
            max_range=self.max_range,
            field_of_view=self.field_of_view,
        )
        _require_nonnegative("RangeBearingSensor", min_range=self.min_range)
        if self.min_range >= self.max_range:
            raise ValueError("RangeBearingSensor.min_range must be below max_range")

    @cached_property
    def R(self) -> np.ndarray:
        """``(2, 2)`` measurement noise covariance (computed once, read-only)."""
        return _read_only(np.diag([self.sigma_range**2, self.sigma_bearing**2]))

    def in_view(self, z: np.ndarray) -> np.ndarray:
        """``(M,)`` bool: measurements ``(M, 2)`` inside the range limits and field of view."""
        r, b = z[:, 0], z[:, 1]
        inside = (r >= self.min_range) & (r <= self.max_range)
        if self.field_of_view < 2.0 * math.pi:
            inside &= np.abs(b) <= 0.5 * self.field_of_view
        return inside

    @staticmethod
    def is_valid(z: np.ndarray) -> np.ndarray:
        """``(k,)`` bool: finite measurements ``(k, 2)`` with a positive range."""
        return np.isfinite(z).all(axis=1) & (z[:, 0] > 0)

    @staticmethod
    def residual(z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        """``z − z_hat`` over the last axis ``[r, β]`` (broadcast), the bearing difference wrapped."""
        nu = _floats(np.asarray(z, dtype=float) - z_hat)
        kernels.wrap_bearings(nu.reshape(-1, 2))  # a view: wraps nu's bearings in place
        return nu

    @staticmethod
    def observe(pose: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        """``h(pose, landmarks)``: ``(M, 2)`` noise-free ``[r, β]`` of landmarks ``(M, 2)``."""
        d = np.asarray(landmarks, dtype=float).reshape(-1, 2) - pose[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        b = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - pose[2])
        return np.column_stack([r, b])

    @staticmethod
    def jacobians(pose: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(H_pose (M, 2, 3), H_landmark (M, 2, 2))`` of ``h`` at ``(pose, landmarks)``."""
        d = np.asarray(landmarks, dtype=float).reshape(-1, 2) - pose[:2]
        q = d[:, 0] ** 2 + d[:, 1] ** 2
        r = np.sqrt(q)
        m = len(d)
        H_l = np.empty((m, 2, 2))
        H_l[:, 0, 0] = d[:, 0] / r
        H_l[:, 0, 1] = d[:, 1] / r
        H_l[:, 1, 0] = -d[:, 1] / q
        H_l[:, 1, 1] = d[:, 0] / q
        H_p = np.zeros((m, 2, 3))
        H_p[:, :, :2] = -H_l
        H_p[:, 1, 2] = -1.0
        return H_p, H_l

    @staticmethod
    def linearise(pose: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z_hat (M, 2), H (M, 2, 5))``: :meth:`observe` and :meth:`jacobians` in one pass,
        ``H = [H_pose | H_landmark]`` (the same formulas, one compiled loop:
        :func:`submap_slam.kernels.range_bearing_linearise`)."""
        return kernels.range_bearing_linearise(_floats(pose), _floats(landmarks).reshape(-1, 2))

    @staticmethod
    def innovation(pose: np.ndarray, z: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(ν (M, 2), H (M, 2, 5))``: ``ν = z − h(pose, landmarks)`` (bearing wrapped once:
        ``wrap(β − atan2(Δy, Δx) + θ)``) and the Jacobian of :meth:`linearise`, for measurements
        ``z (M, 2)`` of ``landmarks (M, 2)`` (one compiled loop:
        :func:`submap_slam.kernels.range_bearing_innovation`)."""
        return kernels.range_bearing_innovation(_floats(pose), _floats(z).reshape(-1, 2),
                                                _floats(landmarks).reshape(-1, 2))

    @staticmethod
    def inverse(pose: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``g(pose, z)``: landmark positions ``(k, 2)`` from measurements ``(k, 2)``."""
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        a = pose[2] + z[:, 1]
        return np.column_stack([pose[0] + z[:, 0] * np.cos(a), pose[1] + z[:, 0] * np.sin(a)])

    @staticmethod
    def inverse_jacobians(pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(G_pose (k, 2, 3), G_z (k, 2, 2))`` of ``g`` at ``(pose, z)``."""
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        a = pose[2] + z[:, 1]
        c, s = np.cos(a), np.sin(a)
        r = z[:, 0]
        k = len(z)
        G_p = np.zeros((k, 2, 3))
        G_p[:, 0, 0] = 1.0
        G_p[:, 1, 1] = 1.0
        G_p[:, 0, 2] = -r * s
        G_p[:, 1, 2] = r * c
        G_z = np.empty((k, 2, 2))
        G_z[:, 0, 0] = c
        G_z[:, 0, 1] = -r * s
        G_z[:, 1, 0] = s
        G_z[:, 1, 1] = r * c
        return G_p, G_z

    @staticmethod
    def initialise(pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(g (k, 2), G_pose (k, 2, 3), G_z (k, 2, 2))``: :meth:`inverse` and
        :meth:`inverse_jacobians` in one pass (the same arithmetic; fewer array operations)."""
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        k = len(z)
        a = pose[2] + z[:, 1]
        c, s = np.cos(a), np.sin(a)
        rc, rs = z[:, 0] * c, z[:, 0] * s
        xy = np.empty((k, 2))
        np.add(pose[0], rc, out=xy[:, 0])
        np.add(pose[1], rs, out=xy[:, 1])
        G_p = np.empty((k, 2, 3))
        G_p[:, :, :2] = _EYE2
        np.negative(rs, out=G_p[:, 0, 2])
        G_p[:, 1, 2] = rc
        G_z = np.empty((k, 2, 2))
        G_z[:, 0, 0] = c
        np.negative(rs, out=G_z[:, 0, 1])
        G_z[:, 1, 0] = s
        G_z[:, 1, 1] = rc
        return xy, G_p, G_z


@dataclass(frozen=True)
class CartesianSensor:
    """A landmark observed as a point ``z = [x, y]`` in the robot frame (x forward, y left).

    ``h(pose, l) = R(θ)ᵀ (l − p)``. The pre-processed Victoria Park and g2o ``EDGE_SE2_XY``
    logs observe landmarks this way; with a fixed heading the model is linear.

    Attributes:
        sigma_x, sigma_y: m, standard deviations along the robot's axes.
        max_range: m, range beyond which landmarks are not expected (association candidates).
    """

    sigma_x: float = 0.1
    sigma_y: float = 0.1
    max_range: float = 30.0

    def __post_init__(self) -> None:
        _require_positive("CartesianSensor", sigma_x=self.sigma_x, sigma_y=self.sigma_y, max_range=self.max_range)

    @cached_property
    def R(self) -> np.ndarray:
        """``(2, 2)`` measurement noise covariance (computed once, read-only)."""
        return _read_only(np.diag([self.sigma_x**2, self.sigma_y**2]))

    def in_view(self, z: np.ndarray) -> np.ndarray:
        return np.hypot(z[:, 0], z[:, 1]) <= self.max_range

    @staticmethod
    def is_valid(z: np.ndarray) -> np.ndarray:
        """``(k,)`` bool: finite measurements ``(k, 2)`` (a point may lie anywhere around the robot)."""
        return np.isfinite(z).all(axis=1)

    @staticmethod
    def residual(z: np.ndarray, z_hat: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=float) - z_hat

    @staticmethod
    def observe(pose: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
        d = np.asarray(landmarks, dtype=float).reshape(-1, 2) - pose[:2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])

    @staticmethod
    def jacobians(pose: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = np.asarray(landmarks, dtype=float).reshape(-1, 2) - pose[:2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        m = len(d)
        Rt = np.array([[c, s], [-s, c]])
        H_l = np.broadcast_to(Rt, (m, 2, 2)).copy()
        H_p = np.empty((m, 2, 3))
        H_p[:, :, :2] = -Rt
        H_p[:, 0, 2] = -s * d[:, 0] + c * d[:, 1]
        H_p[:, 1, 2] = -c * d[:, 0] - s * d[:, 1]
        return H_p, H_l

    @staticmethod
    def linearise(pose: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(z_hat (M, 2), H (M, 2, 5))``: :meth:`observe` and :meth:`jacobians` in one pass,
        ``H = [H_pose | H_landmark]``."""
        d = np.asarray(landmarks, dtype=float).reshape(-1, 2) - pose[:2]
        dx, dy = d[:, 0], d[:, 1]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        z_hat = np.empty((len(d), 2))
        z_hat[:, 0] = c * dx + s * dy
        z_hat[:, 1] = -s * dx + c * dy
        H = np.empty((len(d), 2, 5))
        H[:, :, 3:] = ((c, s), (-s, c))
        H[:, :, :2] = -H[:, :, 3:]
        H[:, 0, 2] = z_hat[:, 1]
        H[:, 1, 2] = -z_hat[:, 0]
        return z_hat, H

    @classmethod
    def innovation(cls, pose: np.ndarray, z: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(ν = z − h(pose, landmarks) (M, 2), H (M, 2, 5))`` (see :meth:`linearise`)."""
        z_hat, H = cls.linearise(pose, landmarks)
        return np.subtract(z, z_hat), H

    @staticmethod
    def inverse(pose: np.ndarray, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return np.column_stack([pose[0] + c * z[:, 0] - s * z[:, 1], pose[1] + s * z[:, 0] + c * z[:, 1]])

    @staticmethod
    def inverse_jacobians(pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = np.asarray(z, dtype=float).reshape(-1, 2)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        k = len(z)
        G_p = np.zeros((k, 2, 3))
        G_p[:, 0, 0] = G_p[:, 1, 1] = 1.0
        G_p[:, 0, 2] = -s * z[:, 0] - c * z[:, 1]
        G_p[:, 1, 2] = c * z[:, 0] - s * z[:, 1]
        G_z = np.broadcast_to(np.array([[c, -s], [s, c]]), (k, 2, 2)).copy()
        return G_p, G_z

    @classmethod
    def initialise(cls, pose: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(g (k, 2), G_pose (k, 2, 3), G_z (k, 2, 2))``: :meth:`inverse` and :meth:`inverse_jacobians`."""
        return cls.inverse(pose, z), *cls.inverse_jacobians(pose, z)


ObservationModel = RangeBearingSensor | CartesianSensor
"""Any landmark observation model: ``observe``, ``jacobians``, ``linearise``, ``innovation``, ``inverse``, ``inverse_jacobians``, ``initialise``,
``residual``, ``is_valid``, ``R``, ``max_range``, ``in_view``, all on ``(k, 2)`` measurements."""
