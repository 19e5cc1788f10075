"""Image augmentations of DrQ-fD: random shift (DrQ/RAD) and a random SO(2) rotation of image and action."""

from __future__ import annotations

import torch as th
import torch.nn.functional as F

from sb3_symvd.symmetry import BULLETARM_LAYOUT, ActionLayout, GroupElement, SymmetryGroup


def random_shift(images: th.Tensor, pad: int = 4) -> th.Tensor:
    """Pad ``(B, C, H, W)`` images by ``pad`` pixels (edge replication) and crop each back at a random offset.

    Every sample gets its own integer shift in ``[-pad, pad]^2`` (DrQ's random shift).
    """
    if pad <= 0:
        return images
    batch, channels, height, width = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    offsets = th.randint(0, 2 * pad + 1, (2, batch), device=images.device)
    rows = (offsets[0, :, None] + th.arange(height, device=images.device))[:, None, :, None]
    cols = (offsets[1, :, None] + th.arange(width, device=images.device))[:, None, None, :]
    batch_index = th.arange(batch, device=images.device)[:, None, None, None]
    channel_index = th.arange(channels, device=images.device)[None, :, None, None]
    return padded[batch_index, channel_index, rows, cols]


def random_rotation(
    images: tuple[th.Tensor, ...],
    actions: tuple[th.Tensor, ...],
    n_angles: int = 16,
    layout: ActionLayout = BULLETARM_LAYOUT,
) -> tuple[tuple[th.Tensor, ...], tuple[th.Tensor, ...]]:
    """Rotate each sample's images and actions by the same random angle from ``{2 pi k / n_angles}``.

    :param images: tensors ``(B, C, H, W)`` (e.g. obs and next obs) turned with the symmetry module's ``L_g``
        (bilinear, zero padding, off the multiples of 90 degrees).
    :param actions: tensors ``(B, layout.dim)`` in [-1, 1] turned with ``R_g`` (their planar pair) and clipped back
        to the box.
    :param layout: the action layout (the env's ``action_layout``).
    """
    group = SymmetryGroup(n_angles, layout=layout)
    batch = images[0].shape[0]
    index = th.randint(0, n_angles, (batch,), device=images[0].device)
    out_images = [x.clone() for x in images]
    out_actions = [a.clone() for a in actions]
    for k in th.unique(index).tolist():
        if k == 0:
            continue
        rows, g = index == k, GroupElement(int(k))
        for source, target in zip(images, out_images):
            target[rows] = group.transform_image(source[rows], g)
        for source, target in zip(actions, out_actions):
            target[rows] = group.transform_action(source[rows], g).clamp(-1.0, 1.0)
    return tuple(out_images), tuple(out_actions)
