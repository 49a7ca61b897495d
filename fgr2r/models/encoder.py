"""The instruction encoder: word embedding + LSTM (optionally bidirectional) over padded ids."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from fgr2r.models.dropout import Dropout
from fgr2r.models.recurrent import run_lstm


@dataclass
class EncodedInstruction:
    """``context`` (B, L, H) encoder states (zeros past each length), ``mask`` (B, L) bool real
    positions, final ``h``/``c`` (B, H) (both directions concatenated when bidirectional)."""

    context: torch.Tensor
    mask: torch.Tensor
    h: torch.Tensor
    c: torch.Tensor


class InstructionEncoder(nn.Module):
    """Embedding(V, E, padding 0) -> dropout -> LSTM(E -> H) over the real positions -> dropout.

    ``hidden`` is the size of the output states; a bidirectional encoder uses H/2 per direction.
    """

    def __init__(self, vocab_size: int, embedding: int = 256, hidden: int = 512, bidirectional: bool = False,
                 dropout: float = 0.5, output_dropout: bool = True):
        super().__init__()
        if bidirectional and hidden % 2:
            raise ValueError("a bidirectional encoder needs an even hidden size")
        self.embedding = nn.Embedding(vocab_size, embedding, padding_idx=0)
        self.lstm = nn.LSTM(embedding, hidden // 2 if bidirectional else hidden, batch_first=True,
                            bidirectional=bidirectional)
        self.dropout = Dropout(dropout)
        self.output_dropout = output_dropout
        self.hidden = hidden

    def forward(self, ids: torch.Tensor, lengths: torch.Tensor) -> EncodedInstruction:
        """ids (B, L) long, lengths (B,) long (>= 1)."""
        emb = self.dropout(self.embedding(ids))  # (B, L, E)
        context, (h, c) = run_lstm(self.lstm, emb, lengths)  # (B, L, H), as packed nn.LSTM
        if self.output_dropout:
            context = self.dropout(context)
        h = torch.cat(list(h), dim=-1)  # (B, H): last layer, directions side by side
        c = torch.cat(list(c), dim=-1)
        mask = torch.arange(ids.shape[1], device=ids.device)[None, :] < lengths.to(ids.device)[:, None]
        return EncodedInstruction(context, mask, h, c)
