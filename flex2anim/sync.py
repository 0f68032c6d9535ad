"""Synchronising views recorded without a shared clock, from the 2D keypoints alone.

Each view is a :class:`Track`: ``(T_k, N, 3)`` pixel keypoints at its own frame rate. The views
are brought to one rate (the highest; lower ones are linearly interpolated in time,
:func:`flex2anim.resample.resample_at_times`), then for every pair of views the time lag that
makes them one consistent multi-view recording is found:

* the joints compared are the model's 19 input joints (:func:`flex2anim.keypoints.mapping.to_input_joints`),
  the same body points for every detector's layout (a face-heavy layout does not dominate), made without
  the face keypoints (so without the head joint, and the head top where the layout has none): the face
  turns with the head more than with the body, and detectors place it least alike across views (on the
  Pose2Sim demo's MediaPipe detections, 10 rather than 7 of the 12 cut sets of
  ``benchmarks/video_detection.py`` had every offset within one frame, on the detections of the
  machine that measured it: they differ between machines; OpenPose's stayed within 0.6 frame either way);
* the cameras stand still and see one person, so at the right lag every joint of every shared
  frame is a correspondence of one rigid two-view geometry: ``x_b^T F x_a = 0`` for a single
  fundamental matrix ``F``. At a wrong lag the poses differ and no ``F`` fits them all;
* score of a lag: fit ``F`` to all those correspondences (normalised eight-point algorithm,
  refitted ``TRIM_ROUNDS`` times on the ``KEEP`` best-fitting fraction, so that detector errors
  such as a left/right label swap do not count) and take the RMS-of-median Sampson distance in
  normalised image units; lags are tried while the views overlap by at least ``MIN_OVERLAP`` of
  the shorter one and share ``MIN_POINTS`` correspondences; the best lag is refined to a
  fraction of a frame by a parabola through its neighbours;
* pair confidence: ``1 - e1 / e2`` in ``[0, 1]``, ``e1`` the best score and ``e2`` the best one
  more than ``PEAK_EXCLUSION`` frames from it (how clearly the best lag wins);
* a view whose detector labelled left and right the other way round (a person seen from behind)
  is scored both ways: a pair's lag comes from the exchanged labels where their best score is at
  most :data:`MIRROR_GAIN` of the labels' own (a view swapped for only a stretch of frames fits
  neither way much better, and then the labels as they are decide);
* the offsets of all views at once: weighted least squares over the pairwise lags (weights: the
  pair confidences), view 0 fixed at 0, so that one poor pair is outvoted by the others; each
  view's confidence is the largest confidence among its pairs.

An offset ``o_k`` (seconds) means view ``k``'s frame 0 shows the moment view 0 shows at time
``o_k`` (positive: view ``k`` started later). The views are then cut to the span all of them
cover and resampled onto one timeline (:func:`align_tracks`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from flex2anim.errors import InputError
from flex2anim.keypoints.clip import KeypointClip, View, validate_clip
from flex2anim.keypoints.layouts import face_indices, mirror_indices
from flex2anim.keypoints.mapping import keypoints_to_input_joints
from flex2anim.resample import rate_positions, resample_at_times

#: Lags are tried while two views overlap by at least this fraction of the shorter one.
MIN_OVERLAP = 0.5
#: A lag is scored when the views share at least this many joint correspondences.
MIN_POINTS = 30
#: Fraction of correspondences kept in each refit of the fundamental matrix.
KEEP = 0.7
TRIM_ROUNDS = 2
#: The runner-up lag is sought this many frames (or more) away from the best lag.
PEAK_EXCLUSION = 3
#: Views longer than this many times the shortest are refused (not the same take).
MAX_LENGTH_RATIO = 3.0
#: The synchronised span must cover at least this fraction of the shortest view.
MIN_COMMON_FRACTION = 0.25
#: A view counts as mirrored when its joints with left and right exchanged fit one two-view
#: geometry (with the reference view, or in a pair) at most this share as badly as its labels do.
MIRROR_GAIN = 0.5


@dataclass(frozen=True)
class Track:
    """One view before synchronisation.

    Attributes:
        name: view name.
        keypoints: ``(T, N, 3)`` pixel ``x, y`` and confidence (``c = 0`` missing).
        fps: the view's own frame rate.
        width, height: image size in pixels.
    """

    name: str
    keypoints: np.ndarray
    fps: float
    width: int
    height: int

    @property
    def duration(self) -> float:
        """Seconds."""
        return len(self.keypoints) / self.fps


@dataclass(frozen=True)
class SyncResult:
    """Offsets found (or given) and the views cut to their common span.

    Attributes:
        offsets: per view, seconds (module docstring); view 0 is 0.
        confidence: per view in ``[0, 1]`` (1 for view 0 and for given offsets); NaN when unknown.
        fps: the common frame rate.
        clip: the synchronised clip (all views on one timeline, equal length).
        start: seconds of view 0's time at which the clip's frame 0 lies.
    """

    offsets: tuple[float, ...]
    confidence: tuple[float, ...]
    fps: float
    clip: KeypointClip
    start: float


def tracks_of_clip(clip: KeypointClip) -> list[Track]:
    """The views of a (synchronous-looking) clip as tracks at the clip's rate."""
    return [Track(v.name, v.keypoints, clip.fps, v.width, v.height) for v in clip.views]


def check_lengths(tracks: Sequence[Track], source: str | None = None) -> None:
    """Refuse views whose durations differ by more than :data:`MAX_LENGTH_RATIO`."""
    durations = [t.duration for t in tracks]
    if max(durations) > MAX_LENGTH_RATIO * min(durations):
        listing = ", ".join(f"{t.name} {t.duration:.1f} s" for t in tracks)
        raise InputError(f"views of wildly different lengths ({listing}): not one take? cut them to the same action", source)


def _hartley(points: np.ndarray) -> np.ndarray:
    """``(3, 3)`` similarity moving ``(M, 2)`` points to their centroid, mean distance sqrt(2)."""
    centre = points.mean(axis=0)
    scale = np.sqrt(2.0) / max(float(np.linalg.norm(points - centre, axis=1).mean()), 1e-9)
    return np.array([[scale, 0.0, -scale * centre[0]], [0.0, scale, -scale * centre[1]], [0.0, 0.0, 1.0]])


def epipolar_error(a: np.ndarray, b: np.ndarray) -> float:
    """How well one fundamental matrix explains ``(M, 2)`` pixel correspondences ``a`` <-> ``b``:
    the square root of the median Sampson distance after trimmed refits (module docstring),
    in normalised image units."""
    ha = np.c_[a, np.ones(len(a))] @ _hartley(a).T
    hb = np.c_[b, np.ones(len(b))] @ _hartley(b).T
    rows = np.einsum("ni,nj->nij", hb, ha).reshape(-1, 9)
    use = np.ones(len(rows), dtype=bool)
    for _ in range(TRIM_ROUNDS + 1):
        _, vectors = np.linalg.eigh(rows[use].T @ rows[use])
        u, s, vt = np.linalg.svd(vectors[:, 0].reshape(3, 3))
        fundamental = u @ np.diag([s[0], s[1], 0.0]) @ vt
        fa, fb = ha @ fundamental.T, hb @ fundamental
        error = np.sum(hb * fa, axis=1) ** 2 / np.maximum(fa[:, 0] ** 2 + fa[:, 1] ** 2 + fb[:, 0] ** 2 + fb[:, 1] ** 2, 1e-12)
        use = error <= np.quantile(error, KEEP)
    return float(np.sqrt(np.median(error)))


def lag_errors(a: np.ndarray, b: np.ndarray, lags: np.ndarray) -> np.ndarray:
    """:func:`epipolar_error` of keypoints ``a`` ``(Ta, N, 3)`` and ``b`` ``(Tb, N, 3)`` for each lag
    (``b[i]`` against ``a[i + lag]``); NaN where fewer than ``MIN_POINTS`` joints are shared."""
    errors = np.full(len(lags), np.nan)
    for index, lag in enumerate(lags):
        start_a, start_b = max(int(lag), 0), max(-int(lag), 0)
        length = min(len(a) - start_a, len(b) - start_b)
        if length < 1:
            continue
        x, y = a[start_a:start_a + length], b[start_b:start_b + length]
        both = (x[..., 2] > 0) & (y[..., 2] > 0)
        if both.sum() >= MIN_POINTS:
            errors[index] = epipolar_error(x[..., :2][both], y[..., :2][both])
    return errors


def pair_lag(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """``(lag, error, confidence)`` lining up keypoints ``b`` on ``a``: ``b[i]`` matches
    ``a[i + lag]`` (frames, sub-frame). Lag NaN and confidence 0 when nothing overlaps enough."""
    shortest = min(len(a), len(b))
    overlap = max(int(np.ceil(MIN_OVERLAP * shortest)), 2)
    lags = np.arange(-(len(b) - overlap), len(a) - overlap + 1)
    errors = lag_errors(a, b, lags)
    if not np.any(np.isfinite(errors)):
        return float("nan"), float("nan"), 0.0
    best = int(np.nanargmin(errors))
    low = float(errors[best])
    far = (np.abs(lags - lags[best]) > PEAK_EXCLUSION) & np.isfinite(errors)
    runner = float(np.min(errors[far])) if np.any(far) else np.inf
    confidence = float(np.clip(1.0 - low / runner, 0.0, 1.0)) if np.isfinite(runner) and runner > 0 else 0.0
    shift = 0.0
    if 0 < best < len(errors) - 1 and np.isfinite(errors[best - 1]) and np.isfinite(errors[best + 1]):
        left, right = errors[best - 1], errors[best + 1]
        curvature = left - 2 * low + right
        if curvature > 0:
            shift = float(np.clip(0.5 * (left - right) / curvature, -0.5, 0.5))
    return float(lags[best]) + shift, low, confidence


def estimate_offsets(tracks: Sequence[Track], layout: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``(offsets (K,) seconds, confidence (K,), common fps)`` of tracks in ``layout`` (module docstring)."""
    fps = max(t.fps for t in tracks)
    mirror = mirror_indices(layout)
    face = face_indices(layout)

    def signal(track: Track, keypoints: np.ndarray) -> np.ndarray:
        body = keypoints.copy()
        body[..., face, 2] = 0.0
        return resample_at_times(keypoints_to_input_joints(body, layout), track.fps,
                                 rate_positions(len(keypoints), track.fps, fps) / track.fps)

    signals = [signal(t, t.keypoints) for t in tracks]
    sided = bool(np.any(mirror != np.arange(len(mirror))))  # a layout without left and right has nothing to exchange
    mirrored = [signal(t, t.keypoints[:, mirror]) if sided and k > 0 else None for k, t in enumerate(tracks)]
    count = len(tracks)
    rows, targets, weights = [], [], []
    confidence = np.zeros(count)
    confidence[0] = 1.0
    for i in range(count):
        for j in range(i + 1, count):
            # As labelled, or with one view's left and right exchanged (a detector that reads a person
            # seen from behind as facing it labels a whole view mirrored) where that fits clearly better.
            lag, error, conf = pair_lag(signals[i], signals[j])
            if mirrored[j] is not None:
                exchanged = pair_lag(signals[i], mirrored[j])
                if exchanged[1] <= MIRROR_GAIN * error or (np.isfinite(exchanged[1]) and not np.isfinite(error)):
                    lag, _, conf = exchanged
            if not np.isfinite(lag) or conf <= 0:
                continue
            row = np.zeros(count)
            row[j], row[i] = 1.0, -1.0
            rows.append(row)
            targets.append(lag / fps)
            weights.append(conf)
            confidence[i], confidence[j] = max(confidence[i], conf), max(confidence[j], conf)
    anchor = np.zeros(count)
    anchor[0] = 1.0
    system = np.array(rows + [anchor]) if rows else anchor[None]
    weight = np.sqrt(np.array(weights + [1.0]))
    goal = np.array(targets + [0.0])
    offsets, *_ = np.linalg.lstsq(system * weight[:, None], goal * weight, rcond=None)
    solved = np.abs(system[:-1]).sum(axis=0) > 0 if rows else np.zeros(count, dtype=bool)
    solved[0] = True
    if not solved.all():
        names = ", ".join(t.name for t, ok in zip(tracks, solved) if not ok)
        raise InputError(f"cannot synchronise {names}: too little shared motion with the other views (give --sync offsets)")
    return offsets, confidence, fps


def align_tracks(tracks: Sequence[Track], offsets: Sequence[float], fps: float, layout: str, source: str = "") -> tuple[KeypointClip, float]:
    """Cut the tracks to the span they all cover and resample them onto one ``fps`` timeline.

    Returns the validated clip and the start of its frame 0 in view 0's time (seconds).
    """
    offsets = np.asarray(offsets, dtype=np.float64)
    start = float(max(o for o in offsets))
    end = float(min(o + (len(t.keypoints) - 1) / t.fps for t, o in zip(tracks, offsets)))
    frames = int(np.floor((end - start) * fps + 1e-6)) + 1 if end >= start else 0
    shortest = min(len(t.keypoints) / t.fps for t in tracks)
    if frames < 2 or frames / fps < MIN_COMMON_FRACTION * shortest:
        raise InputError(f"after synchronisation the views share only {max(end - start, 0.0):.2f} s (offsets "
                         f"{', '.join(f'{o:+.3f}' for o in offsets)} s)", source or None)
    times = start + np.arange(frames) / fps
    views = tuple(View(t.name, t.width, t.height, resample_at_times(t.keypoints, t.fps, times - o)) for t, o in zip(tracks, offsets))
    return validate_clip(KeypointClip(fps=fps, layout=layout, views=views, source=source)), start


def parse_offsets(text: str, tracks: Sequence[Track]) -> np.ndarray:
    """``--sync`` offsets: one per view, comma-separated, seconds (``0.117``) or frames of that
    view (``7f``); relative to view 0 (its own value is subtracted)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != len(tracks):
        raise InputError(f"--sync gives {len(parts)} offsets for {len(tracks)} views")
    values = []
    for part, track in zip(parts, tracks):
        try:
            values.append(float(part[:-1]) / track.fps if part.lower().endswith("f") else float(part))
        except ValueError:
            raise InputError(f"--sync offset {part!r} is not a number of seconds or frames (e.g. 0.25 or 15f)") from None
    offsets = np.array(values)
    if not np.all(np.isfinite(offsets)):
        raise InputError("--sync offsets must be finite")
    return offsets - offsets[0]


def synchronise(tracks: Sequence[Track], layout: str, mode: str = "auto", source: str = "") -> SyncResult:
    """Synchronise ``tracks`` by ``mode``: ``"auto"`` (estimated), ``"none"`` (all start together,
    cut to the shortest) or comma-separated offsets (:func:`parse_offsets`)."""
    if not tracks:
        raise InputError("no views to synchronise", source or None)
    check_lengths(tracks, source or None)
    if mode == "auto" and len(tracks) > 1:
        offsets, confidence, fps = estimate_offsets(tracks, layout)
    else:
        fps = max(t.fps for t in tracks)
        offsets = np.zeros(len(tracks)) if mode in ("none", "auto") else parse_offsets(mode, tracks)
        confidence = np.ones(len(tracks))
    clip, start = align_tracks(tracks, offsets, fps, layout, source)
    return SyncResult(tuple(float(o) for o in offsets), tuple(float(c) for c in confidence), fps, clip, start)


def mirrored_views(clip: KeypointClip, reference: int = 0) -> list[int]:
    """The views of a synchronised clip whose detector labelled left and right the other way round
    for the whole clip (a monocular detector's guess for a person seen from behind): with left and
    right exchanged, their joints fit one fundamental matrix with the reference view's
    (:func:`epipolar_error`, frame by frame at lag 0) at most :data:`MIRROR_GAIN` as badly.
    A layout without left/right pairs, or views sharing too few joints, give none."""
    mirror = mirror_indices(clip.layout)
    if len(clip.views) < 2 or np.all(mirror == np.arange(len(mirror))):
        return []
    base = keypoints_to_input_joints(clip.views[reference].keypoints, clip.layout)
    found = []
    for k, view in enumerate(clip.views):
        if k == reference:
            continue
        as_labelled = lag_errors(base, keypoints_to_input_joints(view.keypoints, clip.layout), np.zeros(1))[0]
        exchanged = lag_errors(base, keypoints_to_input_joints(view.keypoints[:, mirror], clip.layout), np.zeros(1))[0]
        if np.isfinite(as_labelled) and np.isfinite(exchanged) and exchanged <= MIRROR_GAIN * as_labelled:
            found.append(k)
    return found


def unmirror(clip: KeypointClip, views: Sequence[int]) -> KeypointClip:
    """The clip with left and right exchanged in ``views`` (:func:`mirrored_views`), and a warning
    naming them."""
    if not views:
        return clip
    mirror = mirror_indices(clip.layout)
    fixed = tuple(replace(v, keypoints=v.keypoints[:, mirror]) if k in views else v for k, v in enumerate(clip.views))
    names = ", ".join(clip.views[k].name for k in views)
    note = f"left and right exchanged in {names}: the labels fit the other views mirrored (a person seen from behind?)"
    return replace(clip, views=fixed, warnings=clip.warnings + (note,))


def describe(result: SyncResult, names: Sequence[str]) -> list[str]:
    """One line per view: offset in seconds and frames, and confidence."""
    lines = []
    for name, offset, conf in zip(names, result.offsets, result.confidence):
        level = "high" if conf >= 0.5 else "medium" if conf >= 0.2 else "low"
        lines.append(f"{name}: {offset:+.3f} s ({offset * result.fps:+.1f} frames at {result.fps:g} fps), "
                     f"confidence {conf:.2f} ({level})")
    return lines
