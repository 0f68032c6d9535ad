"""Left/right label swaps of a 2D detector, found and undone per view from temporal continuity.

A single-view detector sometimes labels the whole body the wrong way round (MediaPipe Pose on a
person seen from behind, e.g. the Pose2Sim demo's cam02, frames 41-73): from one frame to the
next every left keypoint jumps to where the right one was and back. Between frames a real body
moves a little, so the labelling that makes the track continuous is the right one:

* each frame with a detected left/right keypoint is in one of two states, *kept* (the
  detector's labels) or *swapped* (every left/right pair of the layout exchanged,
  :func:`flex2anim.keypoints.layouts.mirror_indices`);
* the cost of going from state ``a`` at one detected frame to state ``b`` at the next is the
  mean pixel distance between their paired keypoints under those states, over the keypoints
  detected in both (central keypoints move the same in every state and are left out);
* the state sequence of least total cost is found exactly by dynamic programming (Viterbi over
  the two states). Continuity alone cannot tell a track from its mirror image, so the sequence
  is read such that most frames keep the detector's labels (the detector is taken to be right
  more often than not; a tie keeps them).

Frames without any left/right keypoint are kept as they are. A real crossing (a person turning
round, one leg passing the other) is continuous either way and is not undone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flex2anim.keypoints.layouts import mirror_indices


@dataclass(frozen=True)
class SwapFix:
    """Keypoints with the swaps undone.

    Attributes:
        keypoints: ``(T, N, 3)`` pixel ``x, y`` and confidence, the swapped frames' left/right pairs exchanged.
        swapped: ``(T,)`` bool, the frames whose labels were exchanged.
    """

    keypoints: np.ndarray
    swapped: np.ndarray


def transition_costs(before: np.ndarray, after: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """``(F, 2, 2)`` costs (pixels) of going from frame ``before[f]`` in state ``a`` to frame
    ``after[f]`` in state ``b`` (0 kept, 1 swapped): the mean distance between the paired
    keypoints (``mirror[j] != j``) detected in both; 0 where none is.

    Args:
        before, after: ``(F, N, 3)`` pixel keypoints of consecutive detected frames.
        mirror: ``(N,)`` the other-side index of each keypoint.
    """
    paired = np.nonzero(mirror != np.arange(len(mirror)))[0]
    costs = np.zeros((len(before), 2, 2))
    for a, index_a in enumerate((paired, mirror[paired])):
        for b, index_b in enumerate((paired, mirror[paired])):
            x, y = before[:, index_a], after[:, index_b]
            both = (x[..., 2] > 0) & (y[..., 2] > 0)
            distance = np.where(both, np.linalg.norm(x[..., :2] - y[..., :2], axis=-1), 0.0)
            costs[:, a, b] = distance.sum(axis=1) / np.maximum(both.sum(axis=1), 1)
    return costs


def best_states(costs: np.ndarray) -> np.ndarray:
    """``(F + 1,)`` states (0 or 1) of least total cost for ``(F, 2, 2)`` transition costs (Viterbi)."""
    total = np.zeros(2)
    choices = np.zeros((len(costs), 2), dtype=np.int64)
    for f, step in enumerate(costs):
        candidates = total[:, None] + step
        choices[f] = np.argmin(candidates, axis=0)
        total = candidates[choices[f], [0, 1]]
    states = np.zeros(len(costs) + 1, dtype=np.int64)
    states[-1] = int(np.argmin(total))
    for f in range(len(costs) - 1, -1, -1):
        states[f] = choices[f, states[f + 1]]
    return states


def fix_left_right_swaps(keypoints: np.ndarray, layout: str) -> SwapFix:
    """Undo a detector's left/right swaps in one view's ``(T, N, 3)`` pixel keypoints of ``layout``
    (module docstring). A layout without left/right pairs is returned unchanged."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    mirror = mirror_indices(layout)
    paired = mirror != np.arange(len(mirror))
    swapped = np.zeros(len(keypoints), dtype=bool)
    frames = np.nonzero(np.any(keypoints[:, paired, 2] > 0, axis=1))[0] if paired.any() else np.zeros(0, dtype=np.int64)
    if len(frames) > 1:
        states = best_states(transition_costs(keypoints[frames[:-1]], keypoints[frames[1:]], mirror))
        if 2 * states.sum() > len(states):
            states = 1 - states
        swapped[frames] = states.astype(bool)
    out = keypoints.copy()
    out[swapped] = keypoints[swapped][:, mirror]
    return SwapFix(out, swapped)
