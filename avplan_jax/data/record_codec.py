"""Data-model pytrees (`Sample`, `SceneLog`) as tfds feature dicts, and back.

A *record* is the nested dict of a struct's fields holding numpy arrays (the nested
`map` struct becomes a nested dict). Every leaf is stored as zlib-compressed raw
bytes (`tfds.features.Encoding.ZLIB`): raw bytes keep float64 exact (tf.Example
float lists are float32) and padded arrays are mostly zeros, which compress well.

A *spec* is a struct whose leaves are `LeafSpec(shape, dtype)` instead of arrays; it
fixes the record layout before any record is written (tfds needs the features when
the builder is constructed). Shapes are fixed: scene sources pad every scene to
the configured sizes (`SceneSizes`), and a scene that does not fit is an error.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
from typing import Any, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import tensorflow_datasets as tfds

from avplan_jax.data import samples as samples_lib
from avplan_jax.data import structs

# Bump whenever the record layout or its meaning changes; it is part of every
# record key, so datasets written by an older codec are never read as current.
CODEC_VERSION = 1


class LeafSpec(NamedTuple):
  """Shape and dtype of one record leaf."""

  shape: tuple
  dtype: np.dtype


class SceneSizes(NamedTuple):
  """Padded sizes of a scene record: F, A, L, P, C and Q of `structs.SceneLog`."""

  max_frames: int
  max_agents: int
  max_lanes: int
  lane_points: int
  max_crosswalks: int
  crosswalk_points: int

  @classmethod
  def from_config(cls, data_config) -> "SceneSizes":
    """From `config.data` (or `l5_zarr.SceneReadOptions`, same field names)."""
    return cls(
        max_frames=data_config.max_scene_frames,
        max_agents=data_config.max_scene_agents,
        max_lanes=data_config.max_scene_lanes,
        lane_points=data_config.lane_points,
        max_crosswalks=data_config.max_crosswalks,
        crosswalk_points=data_config.crosswalk_points,
    )


def _leaf(shape, dtype) -> LeafSpec:
  return LeafSpec(tuple(shape), np.dtype(dtype))


def scene_spec(sizes: SceneSizes) -> structs.SceneLog:
  """`SceneLog` of `LeafSpec`s, unbatched."""
  f, a, lanes = sizes.max_frames, sizes.max_agents, sizes.max_lanes
  p, c, q = sizes.lane_points, sizes.max_crosswalks, sizes.crosswalk_points
  f32, i32 = np.float32, np.int32
  return structs.SceneLog(
      scene_index=_leaf((), i32),
      origin=_leaf((2,), np.float64),
      num_frames=_leaf((), i32),
      ego_xy=_leaf((f, 2), f32),
      ego_yaw=_leaf((f,), f32),
      agent_xy=_leaf((f, a, 2), f32),
      agent_yaw=_leaf((f, a), f32),
      agent_extent=_leaf((f, a, 2), f32),
      agent_velocity=_leaf((f, a, 2), f32),
      agent_label=_leaf((f, a), i32),
      agent_label_prob=_leaf((f, a), f32),
      agent_track_id=_leaf((a,), i32),
      agent_valid=_leaf((f, a), bool),
      map=structs.MapPolylines(
          lane_left=_leaf((lanes, p, 2), f32),
          lane_right=_leaf((lanes, p, 2), f32),
          lane_valid=_leaf((lanes, p), bool),
          lane_state=_leaf((lanes,), i32),
          crosswalk=_leaf((c, q, 2), f32),
          crosswalk_valid=_leaf((c, q), bool),
      ),
      lane_state=_leaf((f, lanes), i32),
  )


def _is_leaf_spec(node) -> bool:
  return isinstance(node, LeafSpec)


def abstract(spec_tree):
  """The spec struct with `jax.ShapeDtypeStruct` leaves (for `jax.eval_shape`)."""
  return jax.tree.map(
      lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype),
      spec_tree,
      is_leaf=_is_leaf_spec,
  )


def sample_spec(
    sizes: SceneSizes, shape: samples_lib.SampleShape
) -> structs.Sample:
  """`Sample` of `LeafSpec`s (unbatched) that `samples_at_frames` cuts.

  Derived by abstract evaluation of the sample builder itself, so the record
  layout can never drift from the data model.
  """
  scene = abstract(scene_spec(sizes))
  frames = jax.ShapeDtypeStruct((1,), jnp.int32)
  out = jax.eval_shape(samples_lib.samples_at_frames, scene, frames, shape)
  return jax.tree.map(lambda x: _leaf(x.shape[1:], x.dtype), out)


def features(spec_tree) -> tfds.features.FeaturesDict:
  """tfds features (nested `FeaturesDict` of zlib `Tensor`s) for a spec struct."""

  def convert(node):
    if _is_leaf_spec(node):
      return tfds.features.Tensor(
          shape=node.shape,
          dtype=node.dtype,
          encoding=tfds.features.Encoding.ZLIB,
      )
    return tfds.features.FeaturesDict(
        {
            f.name: convert(getattr(node, f.name))
            for f in dataclasses.fields(node)
        }
    )

  return convert(spec_tree)


def to_record(tree) -> dict[str, Any]:
  """Nested dict of the struct's fields, leaves as numpy arrays."""
  return {
      f.name: (
          to_record(value)
          if dataclasses.is_dataclass(value)
          else np.asarray(value)
      )
      for f in dataclasses.fields(tree)
      for value in [getattr(tree, f.name)]
  }


@functools.cache
def _field_types(cls) -> dict[str, type]:
  """Resolved field annotations of a struct class (they are strings here)."""
  return typing.get_type_hints(cls)


def from_record(cls, record: dict[str, Any], where: str = "record"):
  """Rebuilds a struct of class `cls` (e.g. `structs.Sample`) from its record.

  Args:
    cls: the struct class.
    record: nested dict as written by `to_record` (leaves any leading dims).
    where: names the record in errors (e.g. the dataset path and index).

  Raises:
    KeyError: naming the missing field, when the record lacks one of cls's fields.
  """
  hints = _field_types(cls)
  kwargs = {}
  for field in dataclasses.fields(cls):
    if field.name not in record:
      raise KeyError(
          f"{where}: field {field.name!r} of {cls.__name__} is missing "
          f"(record fields: {sorted(record)}); was it written by "
          f"another codec version?"
      )
    value, kind = record[field.name], hints[field.name]
    kwargs[field.name] = (
        from_record(kind, value, where)
        if dataclasses.is_dataclass(kind)
        else np.asarray(value)
    )
  return cls(**kwargs)


def check_matches(tree, spec_tree, where: str) -> None:
  """Raises ValueError naming the field when `tree` does not fit `spec_tree`.

  Args:
    tree: an unbatched struct of arrays.
    spec_tree: the same struct of `LeafSpec`s.
    where: names the struct in the error, e.g. "scene 3 of /data/train.zarr".
  """
  paths_specs = jax.tree_util.tree_flatten_with_path(
      spec_tree, is_leaf=_is_leaf_spec
  )[0]
  leaves = jax.tree_util.tree_leaves(tree)
  if len(leaves) != len(paths_specs):
    raise ValueError(
        f"{where}: has {len(leaves)} array fields, records expect "
        f"{len(paths_specs)}"
    )
  for (path, spec), value in zip(paths_specs, leaves):
    value = np.asarray(value)
    if value.shape != spec.shape or value.dtype != spec.dtype:
      name = jax.tree_util.keystr(path).lstrip(".")
      raise ValueError(
          f"{where}: field {name} is {value.dtype}{list(value.shape)}, records "
          f"expect {spec.dtype}{list(spec.shape)}; the scene "
          f"source must pad to the configured sizes (config.data)."
      )


def stack(trees: Sequence[Any]) -> Any:
  """Stacks K equal-shaped records or structs into one with leaves (K, ...).

  Plain recursion rather than `jax.tree.map`: this runs once per batch on the
  host, and pytree flattening of K structs costs more than the copies.
  """
  first = trees[0]
  if isinstance(first, dict):
    return {name: stack([tree[name] for tree in trees]) for name in first}
  if dataclasses.is_dataclass(first):
    return type(first)(
        **{
            f.name: stack([getattr(tree, f.name) for tree in trees])
            for f in dataclasses.fields(first)
        }
    )
  return np.stack(trees)


def unstack(record: dict[str, Any]) -> list[dict[str, Any]]:
  """Splits a record with leaves (K, ...) into K records (inverse of `stack`)."""
  leaves, treedef = jax.tree.flatten(record)
  return [
      jax.tree.unflatten(treedef, [leaf[k] for leaf in leaves])
      for k in range(leaves[0].shape[0])
  ]
