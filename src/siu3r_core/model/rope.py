"""2D rotary position embedding (RoPE) as used by the CroCo / DUSt3R ViTs.

Each attention head of width D is split in two halves: the first half is rotated by the token's
row (y) position and the second half by its column (x) position, each half with a 1D RoPE of
inverse frequencies ``1 / base ** (2i / (D/2))`` (F0 = 1). Inside a half the rotation pairs
channel j with channel j + D/4 ("rotate half" layout), not adjacent channels.

The cos / sin tables are computed exactly as the reference implementation does (float32 table
over integer positions 0..max, then gathered), so the result is bit-identical; the tables for a
position grid are built once and reused by every block of a forward pass.
"""

from __future__ import annotations

import torch


def _half_tables(
    half_dim: int, length: int, base: float, device: torch.device, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """cos / sin tables [length, half_dim] for one 1D rotary half."""
    inv_freq = 1.0 / (base ** (torch.arange(0, half_dim, 2, device=device).float() / half_dim))
    t = torch.arange(length, device=device, dtype=inv_freq.dtype)
    freqs = torch.einsum("i,j->ij", t, inv_freq).to(dtype)
    freqs = torch.cat((freqs, freqs), dim=-1)
    return freqs.cos(), freqs.sin()


class RopeTables:
    """Per-token cos / sin factors for a set of 2D positions.

    Attributes:
        cos, sin: [B, 1, N, D] (broadcast over heads) where D is the head width; the first D/2
            channels carry the y rotation and the last D/2 the x rotation.
    """

    def __init__(self, cos: torch.Tensor, sin: torch.Tensor):
        self.cos = cos
        self.sin = sin

    def expand_batch(self, batch: int) -> "RopeTables":
        if self.cos.shape[0] == batch:
            return self
        return RopeTables(self.cos.expand(batch, -1, -1, -1), self.sin.expand(batch, -1, -1, -1))


class RoPE2D(torch.nn.Module):
    """2D RoPE with frequency base ``base`` (100 in CroCo's "RoPE100"). No parameters."""

    def __init__(self, base: float = 100.0):
        super().__init__()
        self.base = float(base)

    def tables(self, positions: torch.Tensor, head_dim: int, dtype: torch.dtype = torch.float32) -> RopeTables:
        """Build the factors for integer positions [B, N, 2] (y, x) and heads of width ``head_dim``."""
        if head_dim % 4 != 0:
            raise ValueError(f"2D RoPE needs a head width divisible by 4, got {head_dim}")
        if positions.dim() != 3 or positions.shape[-1] != 2:
            raise ValueError(f"positions must be [B, N, 2], got {tuple(positions.shape)}")
        half = head_dim // 2
        length = int(positions.max()) + 1
        cos, sin = _half_tables(half, length, self.base, positions.device, dtype)
        py, px = positions[..., 0], positions[..., 1]
        cos_full = torch.cat((cos[py], cos[px]), dim=-1)[:, None]  # [B, 1, N, D]
        sin_full = torch.cat((sin[py], sin[px]), dim=-1)[:, None]
        return RopeTables(cos_full, sin_full)

    @staticmethod
    def apply(tokens: torch.Tensor, tables: RopeTables) -> torch.Tensor:
        """Rotate tokens [B, heads, N, D] by ``tables`` (cos/sin [B or 1, 1, N, D]).

        Inside each half the pair (a, b) = (channel j, channel j + D/4) becomes (a cos - b sin, b cos + a sin);
        written as in-place multiply-adds on channel slices (no rotated copy of the tokens is materialised).
        """
        q = tokens.shape[-1] // 4
        out = tokens * tables.cos
        sin = tables.sin
        for h in (0, 2 * q):  # the y half, then the x half
            a, b = tokens[..., h : h + q], tokens[..., h + q : h + 2 * q]
            out[..., h : h + q].addcmul_(b, sin[..., h : h + q], value=-1.0)
            out[..., h + q : h + 2 * q].addcmul_(a, sin[..., h + q : h + 2 * q])
        return out

    def forward(self, tokens: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """Rotate tokens [B, heads, N, D] at positions [B, N, 2] (y, x)."""
        return self.apply(tokens, self.tables(positions, tokens.shape[-1], tokens.dtype))
