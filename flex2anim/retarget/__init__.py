"""Retargeting a source skeleton's motion onto the canonical skeleton (no IK).

A source skeleton (e.g. from a BVH file) is mapped onto the canonical joints by name (a
:class:`RetargetPreset` or :func:`match_joint_names`).  Every mapped canonical joint ``j``
follows one source joint ``s(j)`` with a constant correction ``C_j``::

    G_can_j(t) = W @ G_src_s(j)(t) @ C_j          (global rotations, W: source world to Y-up)
    L_can_j(t) = G_can_parent(t)^T @ G_can_j(t)   (canonical local rotations)

and the canonical rest offsets are the source bone vectors re-expressed in the canonical
frames, ``o_j = C_parent^T @ v_j`` (``v_j``: vector from the parent's source point to ``j``'s,
in the parent's source frame).  Then FK of the canonical skeleton reproduces the mapped
source positions exactly, whatever ``C`` is; ``C`` only decides what the canonical local
rotations *mean*.  It is chosen from a reference pose of the source (its rest pose, or for
rigs whose rest pose is no T-pose, per-joint axis conventions of the preset) so that there
the canonical skeleton stands in its T-pose frames, with each bone turned by the smallest
rotation onto the source bone:

* ``Hips`` and ``Spine1`` (junctions): up = towards the spine/neck, left = left-minus-right
  hip/arm; the canonical character faces ``left x up`` (+Z).
* one-child joints: the parent's frame swung by the minimal rotation taking the canonical
  bone direction onto the source bone direction (twist kept from the parent);
* end joints (head, hands, toes): the parent's frame.

Canonical joints the source lacks are *virtual*: identity local rotation, offsets that split
the source vector to the next mapped joint by the default proportions, or default offsets
scaled to the source's size where nothing follows (toes, hands, head top).
"""

from flex2anim.retarget.lengths import fit_canonical_lengths, symmetric_source_lengths, to_canonical_lengths
from flex2anim.retarget.mapping import PRIMARY_CHILD, Retargeting, build_retargeting, retarget_rotations, source_point_positions
from flex2anim.retarget.names import match_joint_names, normalise_joint_name, select_preset
from flex2anim.retarget.presets import PRESETS, RetargetPreset, axes_to_matrix

__all__ = [
    "PRESETS",
    "PRIMARY_CHILD",
    "RetargetPreset",
    "Retargeting",
    "axes_to_matrix",
    "build_retargeting",
    "fit_canonical_lengths",
    "match_joint_names",
    "normalise_joint_name",
    "retarget_rotations",
    "select_preset",
    "source_point_positions",
    "symmetric_source_lengths",
    "to_canonical_lengths",
]
