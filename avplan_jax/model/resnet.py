"""ResNet backbones (He et al. 2016) in Flax linen, chosen by name.

The planner's backbone turns a BEV raster (..., H, W, C) into a pooled feature
vector (..., F). Variants differ only in their stage depths and block type:

  resnet_tiny: 2 stages of 1 basic block (CPU presets and tests)
  resnet18:    4 stages (2, 2, 2, 2) basic blocks
  resnet34:    4 stages (3, 4, 6, 3) basic blocks
  resnet50:    4 stages (3, 4, 6, 3) bottleneck blocks (the study's backbone)

Stage s has `width * 2**s` channels (times 4 at a bottleneck's output); every stage
after the first halves the resolution. BatchNorm statistics live in the
"batch_stats" collection. Parameters are float32; `dtype` is the compute dtype.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax.numpy as jnp

from avplan_jax.pipeline.raster import raster_params


class BasicBlock(nn.Module):
  """Two 3x3 convolutions with an identity (or 1x1 projection) shortcut.

  Attributes:
    filters: output channels.
    strides: spatial stride of the first convolution (2 halves H and W).
  """

  filters: int
  conv: Callable[..., nn.Module]
  norm: Callable[..., nn.Module]
  strides: int = 1

  @nn.compact
  def __call__(self, x):
    """x: (..., H, W, C_in) -> (..., H / strides, W / strides, filters)."""
    y = self.conv(self.filters, (3, 3), (self.strides, self.strides))(x)
    y = nn.relu(self.norm()(y))
    y = self.conv(self.filters, (3, 3))(y)
    # Zero-initialised last scale: every block starts as the identity, which
    # keeps deep nets trainable from the first step (Goyal et al. 2017).
    y = self.norm(scale_init=nn.initializers.zeros)(y)
    shortcut = _projected_shortcut(
        x, y.shape[-1], self.strides, self.conv, self.norm
    )
    return nn.relu(shortcut + y)


class BottleneckBlock(nn.Module):
  """1x1 reduce, 3x3, 1x1 expand (x4) convolutions with a shortcut.

  Attributes:
    filters: channels of the inner 3x3 convolution; the output has 4x as many.
    strides: spatial stride of the 3x3 convolution.
  """

  filters: int
  conv: Callable[..., nn.Module]
  norm: Callable[..., nn.Module]
  strides: int = 1

  @nn.compact
  def __call__(self, x):
    """x: (..., H, W, C_in) -> (..., H / strides, W / strides, 4 * filters)."""
    y = nn.relu(self.norm()(self.conv(self.filters, (1, 1))(x)))
    y = self.conv(self.filters, (3, 3), (self.strides, self.strides))(y)
    y = nn.relu(self.norm()(y))
    y = self.conv(4 * self.filters, (1, 1))(y)
    y = self.norm(scale_init=nn.initializers.zeros)(y)
    shortcut = _projected_shortcut(
        x, y.shape[-1], self.strides, self.conv, self.norm
    )
    return nn.relu(shortcut + y)


def _projected_shortcut(x, channels, strides, conv, norm):
  """x itself when shapes match, else a strided 1x1 convolution + norm of it."""
  if x.shape[-1] == channels and strides == 1:
    return x
  y = conv(channels, (1, 1), (strides, strides), name="shortcut_conv")(x)
  return norm(name="shortcut_norm")(y)


class ResNet(nn.Module):
  """Convolutional stem, residual stages, global average pooling.

  Attributes:
    stage_sizes: number of blocks in each stage.
    block: `BasicBlock` or `BottleneckBlock`.
    width: channels of the first stage (64 in the standard ResNets).
    dtype: compute dtype (parameters stay float32).
  """

  stage_sizes: Sequence[int]
  block: Any
  width: int = 64
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, rasters, train: bool):
    """Pooled features of a batch of rasters.

    Args:
      rasters: (B, H, W, C) rasters of any raster dtype (read as coverage
      fractions, see `raster_params.coverage_fraction`); any C.
      train: use batch statistics and update the running averages if True.

    Returns:
      (B, F) float32 features, F = width * 2**(stages-1) (times 4 for a
      bottleneck network).
    """
    conv = functools.partial(
        nn.Conv, use_bias=False, dtype=self.dtype, padding="SAME"
    )
    norm = functools.partial(
        nn.BatchNorm,
        use_running_average=not train,
        momentum=0.9,
        epsilon=1e-5,
        dtype=self.dtype,
    )
    x = raster_params.coverage_fraction(rasters, self.dtype)
    x = conv(self.width, (7, 7), (2, 2), name="stem_conv")(x)
    x = nn.relu(norm(name="stem_norm")(x))
    x = nn.max_pool(x, (3, 3), strides=(2, 2), padding="SAME")
    for stage, num_blocks in enumerate(self.stage_sizes):
      for index in range(num_blocks):
        strides = 2 if stage > 0 and index == 0 else 1
        x = self.block(
            filters=self.width * 2**stage, conv=conv, norm=norm, strides=strides
        )(x)
    return jnp.mean(x, axis=(-3, -2)).astype(jnp.float32)


class BackboneSpec(NamedTuple):
  """Depths and block type of a named ResNet variant."""

  stage_sizes: tuple[int, ...]
  block: Any


BACKBONES = {
    "resnet_tiny": BackboneSpec((1, 1), BasicBlock),
    "resnet18": BackboneSpec((2, 2, 2, 2), BasicBlock),
    "resnet34": BackboneSpec((3, 4, 6, 3), BasicBlock),
    "resnet50": BackboneSpec((3, 4, 6, 3), BottleneckBlock),
}

DTYPES = {
    "float32": jnp.float32,
    "bfloat16": jnp.bfloat16,
    "float16": jnp.float16,
}


def compute_dtype(name: str):
  """The jnp dtype called `name` (config.model.dtype)."""
  if name not in DTYPES:
    raise ValueError(
        f"config.model.dtype={name!r} is not one of {sorted(DTYPES)}"
    )
  return DTYPES[name]


def backbone_from_name(name: str, width: int, dtype: str) -> ResNet:
  """The ResNet called `name` (config.model.name) with `width` stem channels,
  computing in `dtype` (config.model.dtype)."""
  if name not in BACKBONES:
    raise ValueError(
        f"config.model.name={name!r} is not one of {sorted(BACKBONES)}"
    )
  if width < 1:
    raise ValueError(f"config.model.width={width} must be positive")
  spec = BACKBONES[name]
  return ResNet(
      stage_sizes=spec.stage_sizes,
      block=spec.block,
      width=width,
      dtype=compute_dtype(dtype),
  )
