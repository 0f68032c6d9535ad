"""Foot contacts given measured feet: the network's contact probability as the prior, the speeds
and heights of the feet's joints (measured by the calibrated views) as the evidence, Bayes' rule.

Used by :mod:`flex2anim.refine` on the calibration stage's joints; speeds as
:func:`flex2anim.cleanup.foot_speeds` gives them, heights as :func:`flex2anim.floor.heights_above_floor`.
"""

from __future__ import annotations

import numpy as np

from flex2anim.cleanup import foot_speeds

#: Least spread of a planted foot's measured speed, m/s (a planted foot's joints still roll and
#: pivot; on the Pose2Sim demo the standing foot measures 0.0-0.3 m/s).
FOOT_SPEED_NOISE = 0.1
#: Speed spread of a foot in the air, m/s (a swing reaches 2-5 m/s).
SWING_SPEED = 1.5
#: Spread of a planted foot point's height about its resting level, metres.
FLOOR_HEIGHT_NOISE = 0.03
#: Height spread above its resting level of a foot point in the air, metres (a walking swing clears the
#: floor by centimetres, a step up by some 15 cm).
AIR_HEIGHT = 0.1
#: Share of the time a foot in the air is held still (a balance, a pose), not swinging.
HELD_STILL = 0.2
#: A foot point slower than this, m/s, is taken as resting when the floor is fitted.
RESTING_SPEED = 0.3


def contacts_given_measurements(probabilities: np.ndarray, speeds: np.ndarray, noise: np.ndarray | float,
                                contact_sigma: float, heights: np.ndarray | None = None,
                                height_noise: np.ndarray | float = 0.0, swing: float = SWING_SPEED,
                                air: float = AIR_HEIGHT, held: float = HELD_STILL) -> np.ndarray:
    """Contact probabilities after measuring the feet: the network's probability ``p`` as the prior,
    the posterior ``p r / (p r + 1 - p)`` with ``r`` the likelihood ratio of a foot point's
    measurements in contact and in the air, the largest over the foot's points (one point at rest
    is enough).

    In contact a point is still (3D velocity isotropic, spread ``s = sqrt(contact_sigma^2 +
    noise^2)``) at its resting level (height spread ``h = sqrt(FLOOR_HEIGHT_NOISE^2 +
    height_noise^2)``).  In the air it either swings (velocity spread ``swing``; its height tells it
    from a contact no better than its speed does: a swing starts and ends at the floor) or is held
    still (spread ``s``) off the floor (height spread ``a = sqrt(air^2 + height_noise^2)``), at a
    cost of ``held`` (its share of the time in the air, its log scaled by ``1 - h^2 / a^2``: as far
    as the height tells it from a contact); whichever of the two explains the point better counts.
    So without a height (``heights`` not given, NaN, or no better than ``air``) speed only takes a
    contact away (a foot still in the air cannot be told from a planted one; above about 0.5 m/s with
    ``contact_sigma = noise = 0.1`` it is gone), and with one, a foot measured still at its resting
    level gains the contact the network missed and one held still well above it loses it.

    Args:
        probabilities: ``(T, F)`` contact probabilities in ``[0, 1]``.
        speeds: ``(T, F, P)`` measured speeds of each foot's ``P`` points, m/s; NaN where not
            measured (a foot none of whose points is measured keeps its prior).
        noise: measurement spread of those speeds, m/s (broadcast to ``speeds``; ``inf``: no evidence).
        contact_sigma, swing: speed spreads of a planted foot and of one in the air, m/s.
        heights: ``(T, F, P)`` heights above each point's resting level, metres (NaN: unknown;
            :func:`flex2anim.floor.heights_above_floor`), or ``None``.
        height_noise: their measurement spread, metres (broadcast).
        air: height spread of a foot in the air, metres.
        held: share of the time a foot in the air is held still, in ``(0, 1]``.
    """
    speeds = np.asarray(speeds, dtype=np.float64)
    p = np.clip(np.asarray(probabilities, dtype=np.float64), 0.0, 1.0)
    if speeds.ndim != 3 or speeds.shape[:2] != p.shape:
        raise ValueError(f"speeds must be {p.shape + ('P',)}, got {speeds.shape}")
    noise = np.broadcast_to(np.asarray(noise, dtype=np.float64), speeds.shape)
    if not (contact_sigma > 0 and swing > 0 and air > 0 and 0 < held <= 1 and np.all(noise >= 0)):
        raise ValueError(f"spreads must be positive and held in (0, 1], got contact {contact_sigma}, swing {swing}, "
                         f"air {air}, held {held} and noise down to {noise.min()}")
    planted = np.hypot(contact_sigma, noise)
    known = np.isfinite(speeds) & (planted < swing)
    planted = np.where(known, planted, 1.0)
    v2 = np.where(known, speeds, 0.0) ** 2
    still = np.where(known, 3.0 * np.log(swing / planted) - 0.5 * v2 * (1.0 / planted**2 - 1.0 / swing**2), 0.0)
    level = np.zeros(speeds.shape)
    cost = np.zeros(speeds.shape)  # log of what being held still costs a foot in the air
    if heights is not None:
        heights = np.asarray(heights, dtype=np.float64)
        if heights.shape != speeds.shape:
            raise ValueError(f"heights must be {speeds.shape}, got {heights.shape}")
        spread = np.broadcast_to(np.asarray(height_noise, dtype=np.float64), speeds.shape)
        measured = known & np.isfinite(heights) & np.isfinite(spread)
        spread = np.where(measured, spread, 0.0)
        resting, lifted = np.hypot(FLOOR_HEIGHT_NOISE, spread), np.hypot(air, spread)
        h2 = np.where(measured, heights, 0.0) ** 2
        level = np.where(measured, np.log(lifted / resting) - 0.5 * h2 * (1.0 / resting**2 - 1.0 / lifted**2), 0.0)
        cost = np.where(measured, np.log(held) * (1.0 - (resting / lifted) ** 2), 0.0)
    log_ratio = still - np.maximum(0.0, still + cost - level)
    log_ratio = np.where(known, log_ratio, -np.inf).max(-1)
    ratio = np.where(np.isfinite(log_ratio), np.exp(log_ratio), 1.0)
    return p * ratio / np.maximum(p * ratio + 1.0 - p, 1e-12)


def speed_noise_gain(fps: float) -> float:
    """Spread of one component of :func:`flex2anim.cleanup.foot_speeds`' velocity per metre of
    white position noise, s^-1: the norm of its response to a unit displacement of one frame."""
    half = int(fps) + 2  # a second either side: past the smoothing kernel's reach
    impulse = np.zeros((2 * half + 1, 1, 3))
    impulse[half, 0, 0] = 1.0
    return float(np.linalg.norm(foot_speeds(impulse, fps)[:, 0]))
