"""A feature store on a torch device in the simulator's global viewpoint order (:class:`FeatureTable`).

Whole panoramas or single views by global viewpoint index, padding (index -1) as zeros, and the
model inputs (features followed by angle features) built in one buffer, their index arithmetic
and sines and cosines on the host.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from fgr2r.data.features.memmap import MemmapFeatureStore
from fgr2r.data.features.store import (
    NUM_VIEWS,
    VIEW_ELEVATIONS,
    VIEW_HEADINGS,
    FeatureStore,
)

if TYPE_CHECKING:  # torch is only needed by FeatureTable; the converter CLI stays light
    import torch


def _host(x, dtype=None) -> np.ndarray:
    """A numpy array of ``x`` (array, tensor on any device, or number), no copy when it already
    is one of ``dtype`` on the host."""
    if not isinstance(x, np.ndarray) and hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _check_layout(layout: str) -> None:
    if layout not in ("blocks", "interleaved"):
        raise ValueError(f"unknown angle layout '{layout}'; known: blocks, interleaved")


def _panorama_angle_basis() -> np.ndarray:
    """(4, 36 * 4) float32: the 36 views' [sin, cos] of (view heading - h) and of (view elevation
    - e), as a linear map of the agent's [cos h, sin h, cos e, sin e], by sin(a - b) = sin a cos b
    - cos a sin b and cos(a - b) = cos a cos b + sin a sin b. One small product then gives a
    whole batch's panorama angles (``FeatureTable.panorama_with_angles``)."""
    sin_h, cos_h = np.sin(VIEW_HEADINGS), np.cos(VIEW_HEADINGS)
    sin_e, cos_e = np.sin(VIEW_ELEVATIONS), np.cos(VIEW_ELEVATIONS)
    basis = np.zeros((4, NUM_VIEWS, 4))  # agent coefficient, view, output [sin h, cos h, sin e, cos e]
    basis[0, :, 0], basis[1, :, 0] = sin_h, -cos_h
    basis[0, :, 1], basis[1, :, 1] = cos_h, sin_h
    basis[2, :, 2], basis[3, :, 2] = sin_e, -cos_e
    basis[2, :, 3], basis[3, :, 3] = cos_e, sin_e
    return basis.reshape(4, NUM_VIEWS * 4).astype(np.float32)


_PANORAMA_ANGLE_BASIS = _panorama_angle_basis()


class FeatureTable:
    """Features of the simulator's viewpoints as a torch tensor on ``device``.

    ``keys`` (V,) lists the simulator's viewpoints in its global order (global index v =
    ``keys[v]``); they are mapped to store rows once, here (missing ones: one DataError).

    On CPU the store's array is shared, not copied (``zero_copy``): for a
    :class:`MemmapFeatureStore` ``torch.from_numpy`` over a copy-on-write mapping of the file
    (nothing is read up front, a batch reads only its pages, and processes share the page
    cache), for an in-memory store over its array. On other devices the V rows are copied once
    (in chunks of 512 viewpoints, each through a pinned host buffer) into a (V + 1, 36, D) tensor
    in device memory whose last row is zeros, so padded lookups are an ordinary gather (3.1 GB for
    the ResNet-152 features of 10,567 viewpoints); a step then sends only its row indices and
    angles. A shared array cannot grow that row, so there padding is masked instead.

    Padding: index -1 (any negative) in ``vp`` or ``view_ix`` gives a zero vector, so padded
    candidates and the STOP candidate (view -1) need no special case. Other indices must be in
    range (``vp < V``, ``view_ix < 36``); they are not checked, to keep lookups free of syncs.
    """

    def __init__(self, store: FeatureStore, keys: Sequence[str],
                 device: torch.device | str = "cpu"):
        import torch

        self.keys: list[str] = list(keys)
        self.device = torch.device(device)
        self.dim, self.num_views = store.dim, store.num_views
        rows = store.rows_for(self.keys)  # (V,) int64
        num = len(self.keys)
        self._pad = num  # the table index that padding is redirected to
        shared = None  # a writable array over the store's memory, for torch.from_numpy
        with_row = None  # the same plus the store's spare zero view row, flat (N * 36 + 1, D)
        # The row of the flat table ``_flat`` (rows * 36 (+ 1), D) that padded model inputs are
        # gathered from, when it is zeros; None: they are gathered from row 0 and zero-filled.
        self._padding_row: int | None = None
        if self.device.type == "cpu" and len(store) > 0:
            with_row = store.flat_with_padding_row()
            if with_row is not None:
                shared = with_row[:-1].reshape(store.array.shape)
                self._padding_row = len(with_row) - 1
            elif isinstance(store, MemmapFeatureStore):
                shared = store.copy_on_write_array()
            elif store.array.flags.writeable:
                shared = store.array
        self.zero_copy = shared is not None
        if self.zero_copy:
            # Without a padding row, padding is gathered from store row 0 and zeroed afterwards.
            self._data = torch.from_numpy(shared)  # (N, 36, D), the store's memory
            self._flat = (torch.from_numpy(with_row) if with_row is not None
                          else self._data.view(-1, self.dim))
            self._rows: torch.Tensor | None = torch.from_numpy(np.append(rows, 0))  # (V + 1,)
        else:
            from fgr2r.transfers import to_device

            data = torch.zeros((num + 1, self.num_views, self.dim), dtype=torch.float32,
                               device=self.device)  # (V + 1, 36, D); row V stays zero
            for start in range(0, num, 512):  # chunks: no second full-size host copy
                chunk = np.ascontiguousarray(store.array[rows[start:start + 512]])
                data[start:start + len(chunk)] = to_device(chunk, self.device)
            self._data = data
            self._flat = data.view(-1, self.dim)
            self._rows = None
            self._padding_row = num * self.num_views  # row V, view 0: zeros
        # Row of view 0 of each table index in the flat (rows * 36, D) view of ``_data``; the
        # last entry is padding's row, so index -1 lands there without a ``where``.
        # Kept on the host: the index arithmetic of a step runs in numpy (see views_with_angles).
        rows_or_self = self._rows.numpy() if self._rows is not None else np.arange(num + 1)
        self._first_view = rows_or_self * self.num_views  # (V + 1,) int64
        # The flat rows of all 36 views of each table index (V + 1, 36): a panorama's index
        # arithmetic is then one lookup.
        self._view_rows = self._first_view[:, None] + np.arange(self.num_views)

    def __len__(self) -> int:
        return len(self.keys)

    def _gather(self, index: torch.Tensor, pad: torch.Tensor, view_ix: torch.Tensor | None):
        """``self._data`` at table indices ``index`` (...) (and views ``view_ix`` (...)), zeros
        where ``pad`` (...) is true -> (..., 36, D) or (..., D)."""
        import torch

        index = torch.where(pad, self._pad, index)
        if self._rows is not None:
            index = self._rows[index]
        out = self._data[index] if view_ix is None else self._data[index, view_ix]
        if self._rows is not None:
            out = out.masked_fill_(pad.reshape(pad.shape + (1,) * (out.dim() - pad.dim())), 0.0)
        return out

    def panorama(self, vp: torch.Tensor) -> torch.Tensor:
        """All 36 views: ``vp`` (B,) (or any shape (...)) long global viewpoint indices ->
        (B, 36, D) float32 on ``device``; rows where ``vp < 0`` are zeros."""
        import torch

        vp = vp.to(device=self.device, dtype=torch.long)
        return self._gather(vp, vp < 0, None)

    def views(self, vp: torch.Tensor, view_ix: torch.Tensor) -> torch.Tensor:
        """One view per entry: ``vp`` (...) global viewpoint indices and ``view_ix`` (...) view
        indices 0..35 (broadcast together) -> (..., D) float32 on ``device``. Entries with
        ``vp < 0`` or ``view_ix < 0`` (padding, STOP) are zeros."""
        import torch

        vp = vp.to(device=self.device, dtype=torch.long)
        view_ix = view_ix.to(device=self.device, dtype=torch.long)
        vp, view_ix = torch.broadcast_tensors(vp, view_ix)
        pad = (vp < 0) | (view_ix < 0)
        return self._gather(vp, pad, torch.where(pad, 0, view_ix))

    # Model inputs (features followed by angle features) are built with the index arithmetic and
    # the sines and cosines in numpy on the host: a small numpy call costs 1-3 us against 5-15 us
    # for a torch op, and a small store's step is mostly such calls, not bytes. Only the gather,
    # the angle write and the padding fill run on ``device`` (on a GPU the host sends the flat
    # row index and the (N, 4) angles, two small arrays, instead of four index and angle arrays).

    def views_with_angles(self, vp, view_ix, heading, elevation, layout: str = "blocks",
                          repeat: int = 32) -> torch.Tensor:
        """Model inputs in one buffer: the features of ``views(vp, view_ix)`` (..., D) followed by
        ``angle_features(heading, elevation, layout, repeat)`` (..., 4 repeat) -> (..., D + 4 repeat).

        ``vp``, ``view_ix`` (integer) and ``heading``, ``elevation`` (radians) are numpy arrays or
        tensors that broadcast together. Padded entries (``vp`` or ``view_ix`` < 0: padding and
        STOP) are zero in features and angles. The sines and cosines are written straight into
        the buffer, so the repeated angle block of ``angle_features`` is never materialised.
        """
        _check_layout(layout)
        vp, view_ix = _host(vp, np.int64), _host(view_ix, np.int64)
        heading, elevation = _host(heading, np.float32), _host(elevation, np.float32)
        if not vp.shape == view_ix.shape == heading.shape == elevation.shape:
            vp, view_ix, heading, elevation = np.broadcast_arrays(vp, view_ix, heading, elevation)
        shape = vp.shape
        flat = self._first_view[vp].reshape(-1)  # vp -1: padding's row
        flat += np.maximum(view_ix, 0).reshape(-1)
        pad = np.flatnonzero((vp | view_ix) < 0)  # either index negative (two's complement)
        angles = np.empty((2, 2, flat.size), dtype=np.float32)  # [h, e] x [sin, cos]
        both = np.stack((heading.reshape(-1), elevation.reshape(-1)))  # (2, N) float32
        np.sin(both, out=angles[:, 0])
        np.cos(both, out=angles[:, 1])
        return self._inputs(flat, angles.reshape(4, -1).T, pad, layout, repeat).view(*shape, -1)

    def panorama_with_angles(self, vp, heading, elevation=None, layout: str = "blocks",
                             repeat: int = 32) -> torch.Tensor:
        """The 36 views of each viewpoint as model inputs: ``vp`` (...) viewpoint indices and the
        agent's ``heading`` (...) (radians, broadcast with ``vp``) -> (..., 36, D + 4 repeat).

        View j's angles are its centre relative to the agent: heading ``VIEW_HEADINGS[j] -
        heading``; elevation ``VIEW_ELEVATIONS[j] - elevation``, or from the horizon when
        ``elevation`` is None. The same values as ``views_with_angles`` over ``arange(36)``, with
        the sines and cosines of the differences taken from those of the agent's angles (one per
        viewpoint, not 36). Entries with ``vp < 0`` are zeros.
        """
        _check_layout(layout)
        vp, heading = _host(vp, np.int64), _host(heading, np.float32)
        if vp.shape != heading.shape:
            vp, heading = np.broadcast_arrays(vp, heading)
        shape = vp.shape
        flat = self._view_rows[vp].reshape(-1)  # vp -1: padding's row
        missing = (vp < 0).reshape(-1)
        pad = (np.flatnonzero(np.repeat(missing, NUM_VIEWS)) if missing.any()
               else np.empty(0, dtype=np.int64))
        coefficients = np.zeros((vp.size, 4), dtype=np.float32)  # cos h, sin h, cos e, sin e
        np.cos(heading.reshape(-1), out=coefficients[:, 0])
        np.sin(heading.reshape(-1), out=coefficients[:, 1])
        if elevation is None:
            coefficients[:, 2] = 1.0  # e = 0: the views' own elevations
        else:
            elevation = np.broadcast_to(_host(elevation, np.float32), shape).reshape(-1)
            np.cos(elevation, out=coefficients[:, 2])
            np.sin(elevation, out=coefficients[:, 3])
        angles = (coefficients @ _PANORAMA_ANGLE_BASIS).reshape(-1, 4)  # (N * 36, 4)
        out = self._inputs(flat, angles, pad, layout, repeat)
        return out.view(*shape, NUM_VIEWS, -1)

    def _inputs(self, flat: np.ndarray, angles: np.ndarray, pad: np.ndarray, layout: str,
                repeat: int) -> torch.Tensor:
        """Rows ``flat`` (N,) of the flat (rows * 36, D) table followed by the angle features of
        ``angles`` (N, 4), padded rows ``pad`` zero throughout -> (N, D + 4 repeat) on ``device``.
        ``index_select`` with a strided ``out`` writes each feature byte once, no temporary."""
        import torch

        n, dim = flat.size, self.dim
        fill = pad.size and self._padding_row is None
        if pad.size:
            angles[pad] = 0.0
            if not fill:
                flat[pad] = self._padding_row
        out = torch.empty((n, dim + 4 * repeat), dtype=torch.float32, device=self.device)
        torch.index_select(self._flat, 0, self._on_device(flat), out=out[:, :dim])
        parts = self._on_device(angles)  # (N, 4)
        if layout == "blocks":  # [sin h]*r [cos h]*r [sin e]*r [cos e]*r
            out[:, dim:].view(n, 4, repeat).copy_(parts[:, :, None].expand(n, 4, repeat))
        else:  # [sin h, cos h, sin e, cos e]*r
            out[:, dim:].view(n, repeat, 4).copy_(parts[:, None, :].expand(n, repeat, 4))
        if fill:
            out[:, :dim].index_fill_(0, self._on_device(pad), 0.0)
        return out

    def _on_device(self, array: np.ndarray) -> torch.Tensor:
        """``array`` on ``device``: shared on the host; on CUDA copied through pinned memory without
        a host sync (``fgr2r.transfers.to_device``), so the host prepares the next step meanwhile."""
        from fgr2r.transfers import to_device

        return to_device(array, self.device)
