"""A small, numpy-free box space: what the env's observations, states and actions range over.

Shaped like Gymnasium's ``Box`` (``low``, ``high``, ``shape``, ``dtype``, ``contains``, ``sample``)
but in torch, on the env's device, so that a check or a sample needs no host round trip of the
data. Bounds may be infinite (no guaranteed bound); the env documents each one
(:meth:`dualcl.env.pursuit.PursuitEvasionEnv.observation_space`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

#: ``contains`` allows this much beyond a bound: the simulator computes in float32, so a value on a
#: bound (a unit quaternion's component, a speed clamped to the limit) may round a few ulps past it.
ROUNDING_TOLERANCE = 1e-5


@dataclass(frozen=True)
class Box:
    """The box ``low <= x <= high`` (elementwise) of tensors of ``shape`` and ``dtype``.

    ``low`` and ``high`` are tensors of exactly ``shape`` (often expanded views of one row of
    per-feature bounds, so a batched space costs no memory); entries may be -inf / inf.
    """

    low: torch.Tensor
    high: torch.Tensor
    shape: tuple[int, ...]
    dtype: torch.dtype = torch.float32

    def __post_init__(self):
        object.__setattr__(self, "shape", tuple(self.shape))
        for name in ("low", "high"):
            if tuple(getattr(self, name).shape) != self.shape:
                raise ValueError(f"Box.{name} has shape {tuple(getattr(self, name).shape)}, expected {self.shape}")
        if bool((self.low > self.high).any()):
            raise ValueError("Box.low exceeds Box.high somewhere")

    @property
    def device(self) -> torch.device:
        return self.low.device

    def contains(self, x, atol: float = ROUNDING_TOLERANCE) -> bool:
        """True when ``x`` (tensor or array) has the space's shape, is floating point and lies
        within the bounds (up to ``atol`` of float rounding). NaN is never contained."""
        x = torch.as_tensor(x)
        if tuple(x.shape) != self.shape or not x.is_floating_point():
            return False
        x = x.to(self.device)
        return bool(((x >= self.low - atol) & (x <= self.high + atol)).all())

    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """A random element: uniform where both bounds are finite, ``low`` + / ``high`` -
        an exponential where one is, a standard normal where neither is (as Gymnasium's Box)."""
        lo, hi = self.low.to(torch.float32), self.high.to(torch.float32)
        kw = dict(generator=generator, device=self.device)
        u = torch.rand(self.shape, **kw)
        exp = -torch.log1p(-torch.rand(self.shape, **kw))  # Exp(1); log1p keeps it finite
        normal = torch.randn(self.shape, **kw)
        fin_lo, fin_hi = torch.isfinite(lo), torch.isfinite(hi)
        zero = torch.zeros_like(lo)
        lo0, hi0 = torch.where(fin_lo, lo, zero), torch.where(fin_hi, hi, zero)  # no inf - inf = nan
        x = torch.where(fin_lo & fin_hi, lo0 + u * (hi0 - lo0),
                        torch.where(fin_lo, lo0 + exp, torch.where(fin_hi, hi0 - exp, normal)))
        return x.to(self.dtype)
