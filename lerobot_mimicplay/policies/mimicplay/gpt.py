"""A GPT-style causal transformer over per-step tokens (paper appendix "Transformer-based policy
network"): token embeddings + learned positions -> N pre-LayerNorm blocks of causal multi-head
self-attention and a 4x GELU MLP -> final LayerNorm. Causality makes the output at step t depend on
steps <= t only, so one pass supervises every step of a training window and inference reads the
last position.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class CausalSelfAttention(nn.Module):
    def __init__(self, n_embd: int, n_head: int, dropout: float) -> None:
        super().__init__()
        self.qkv = nn.Linear(n_embd, 3 * n_embd)
        self.proj = nn.Linear(n_embd, n_embd)
        self.n_head = n_head
        self.dropout = dropout
        self.resid_dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor, last_only: bool = False) -> Tensor:
        """`last_only`: return only the last position's output (inference reads nothing else), so
        its query is the only one computed; the last step may attend to every step, so no mask."""
        b, t, c = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.n_head, c // self.n_head).permute(2, 0, 3, 1, 4)
        if last_only:
            q, t = q[:, :, -1:], 1
        y = F.scaled_dot_product_attention(
            q, k, v, is_causal=not last_only, dropout_p=self.dropout if self.training else 0.0
        )
        return self.resid_dropout(self.proj(y.transpose(1, 2).reshape(b, t, c)))


class Block(nn.Module):
    def __init__(self, n_embd: int, n_head: int, dropout: float) -> None:
        super().__init__()
        self.ln_attn = nn.LayerNorm(n_embd)
        self.attn = CausalSelfAttention(n_embd, n_head, dropout)
        self.ln_mlp = nn.LayerNorm(n_embd)
        self.mlp = nn.Sequential(
            nn.Linear(n_embd, 4 * n_embd), nn.GELU(), nn.Linear(4 * n_embd, n_embd), nn.Dropout(dropout)
        )

    def forward(self, x: Tensor, last_only: bool = False) -> Tensor:
        x = (x[:, -1:] if last_only else x) + self.attn(self.ln_attn(x), last_only)
        return x + self.mlp(self.ln_mlp(x))


class CausalTransformer(nn.Module):
    """(B, T, n_embd) tokens -> (B, T, n_embd), T <= block_size."""

    def __init__(self, block_size: int, n_layer: int, n_head: int, n_embd: int, dropout: float) -> None:
        super().__init__()
        self.block_size = block_size
        self.position = nn.Parameter(torch.zeros(1, block_size, n_embd))
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList([Block(n_embd, n_head, dropout) for _ in range(n_layer)])
        self.ln_out = nn.LayerNorm(n_embd)
        self.apply(self._init_weights)
        nn.init.normal_(self.position, std=0.02)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear):
            nn.init.normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    def forward(self, tokens: Tensor, last_only: bool = False) -> Tensor:
        """All positions (B, T, n_embd), or with `last_only` the last one (B, 1, n_embd): the final
        block then skips the queries and MLP of positions nobody reads (same values)."""
        t = tokens.shape[1]
        if t > self.block_size:
            raise ValueError(f"Sequence of {t} steps is longer than the context length {self.block_size}.")
        x = self.drop(tokens + self.position[:, :t])
        for i, block in enumerate(self.blocks):
            x = block(x, last_only=last_only and i == len(self.blocks) - 1)
        return self.ln_out(x)
