"""Environmental dropout (EnvDrop, Tan et al. 2019; ``r2r_src/agent.py::rollout`` with a speaker).

One channel mask per augmented batch, m = Dropout_p(ones(D)) (kept channels scaled by
1 / (1 - p)), applied to every view and candidate feature of every item and step of the batch,
for the speaker that re-describes the path and for the listener that follows it: as if the
batch were seen in a new environment whose features lack those channels. It replaces the
listener's ordinary feature dropout on that batch.

:class:`ChannelMaskedFeatures` wraps a :class:`~fgr2r.data.features.FeatureTable`: models read
it through the same methods and see masked visual channels (the angle features a model
appends with ``views_with_angles`` and ``panorama_with_angles`` are left alone).
"""

from __future__ import annotations

import torch


def environment_dropout_mask(dim: int, p: float, generator: torch.Generator | None = None,
                             device: torch.device | str = "cpu") -> torch.Tensor:
    """A channel mask (D,) float32: 0 with probability ``p``, else 1 / (1 - p)."""
    if not 0.0 <= p < 1.0:
        raise ValueError(f"environmental dropout p={p}; it must be in [0, 1)")
    gen_device = generator.device if generator is not None else "cpu"
    keep = torch.rand(dim, generator=generator, device=gen_device) >= p
    return (keep.float() / (1.0 - p)).to(device)


class ChannelMaskedFeatures:
    """A feature table whose visual channels are multiplied by one ``mask`` (D,) everywhere."""

    replaces_feature_dropout = True  # backbones skip their own feature dropout on it

    def __init__(self, table, mask: torch.Tensor):
        if mask.shape != (table.dim,):
            raise ValueError(f"the mask has shape {tuple(mask.shape)}; the features have {table.dim} channels")
        self.table = table
        self.mask = mask.to(table.device)
        self.dim, self.num_views, self.device, self.keys = table.dim, table.num_views, table.device, table.keys

    def __len__(self) -> int:
        return len(self.table)

    def panorama(self, vp: torch.Tensor) -> torch.Tensor:
        """(B, 36, D), masked."""
        return self.table.panorama(vp) * self.mask

    def views(self, vp: torch.Tensor, view_ix: torch.Tensor) -> torch.Tensor:
        """(..., D), masked."""
        return self.table.views(vp, view_ix) * self.mask

    def views_with_angles(self, vp: torch.Tensor, view_ix: torch.Tensor, heading: torch.Tensor,
                          elevation: torch.Tensor, layout: str = "blocks", repeat: int = 32) -> torch.Tensor:
        """(..., D + 4 repeat): the masked features, then the angle features unchanged."""
        out = self.table.views_with_angles(vp, view_ix, heading, elevation, layout, repeat)
        out[..., : self.dim].mul_(self.mask)
        return out

    def panorama_with_angles(self, vp, heading, elevation=None, layout: str = "blocks",
                             repeat: int = 32) -> torch.Tensor:
        """(..., 36, D + 4 repeat): the masked features, then the angle features unchanged."""
        out = self.table.panorama_with_angles(vp, heading, elevation, layout, repeat)
        out[..., : self.dim].mul_(self.mask)
        return out
