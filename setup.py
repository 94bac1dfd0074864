"""Installs avplan_jax: `pip install -e .[test]`."""

import setuptools

INSTALL_REQUIRES = [
    "jax>=0.4.30",
    "flax>=0.10",
    "optax>=0.2.3",
    "orbax-checkpoint>=0.11",
    "numpy>=1.26",
    # Used without TensorFlow: array_record files read through tfds data sources.
    "tensorflow-datasets>=4.9.7",
    "array_record>=0.5",
    # Host input pipeline with worker processes and checkpointed positions
    # (config.data.loader="grain"; data/loader.py).
    "grain>=0.2.19",  # the version tested (top-level API, grain.checkpoint)
    # tfds 4.9 imports it for builders defined inside a package, but does not
    # declare it (our record builders live in avplan_jax.data).
    "importlib_resources>=6.0",
    "ml-collections>=1.0",
    # Claims on data folders that several cluster jobs may provision at once
    # (data/claims.py).
    "filelock>=3.12",
    "absl-py>=2.0",
    # zarr-python 3 refuses the structured (record) dtypes of the L5 zarr v2 layout,
    # and tensorstore cannot read its <U16 fields; zarr 2.18 reads and writes both.
    "zarr>=2.18,<3",
    "numcodecs>=0.12",
    # Geodetic conversion of the L5 semantic map (local ENU -> ECEF).
    "pyproj>=3.6",
    # Parsing semantic_map.pb with a schema subset owned by this project.
    "protobuf>=4.25",
    # Spatial index over map elements (cKDTree).
    "scipy>=1.11",
    "matplotlib>=3.8",
    "pillow>=10.0",
    "tqdm>=4.66",
    # TensorBoard event files of the training metrics without TensorFlow.
    "tensorboardX>=2.6",
]

TEST_REQUIRES = [
    "pytest>=8",
    "pytest-xdist>=3.5",
    "nbformat>=5.9",
    "nbclient>=0.10",
    "ipykernel>=6.29",
    # Style kept by tools (.ci/run checks both before the tests): ruff lints
    # (ruff.toml), pyink formats (pyink.toml). Pinned: a new formatter version
    # may format differently, and the check must not move under a commit.
    "ruff==0.17.7",
    "pyink==26.5.1",
]

# `pip install -e .[cluster]`: sweeps and the study as SLURM jobs
# (--launcher=slurm; workflows/cluster.py).
CLUSTER_REQUIRES = [
    "submitit>=1.5",  # the version tested
]

# `pip install -e .[notebooks]`: run the notebooks in Jupyter, or headless
# with `jupyter nbconvert --to notebook --execute` (see the README).
NOTEBOOKS_REQUIRES = [
    "jupyter>=1.0",
    "nbconvert>=7.0",
    "nbclient>=0.10",
    "ipykernel>=6.29",
]

# `pip install -e .[tensorboard]`: the viewer of the event files that
# training writes (tensorboardX, a core dependency, only writes them).
TENSORBOARD_REQUIRES = [
    "tensorboard>=2.15",
]

BEAM_REQUIRES = [
    "apache-beam>=2.78",  # the version tested
]

setuptools.setup(
    name="avplan_jax",
    version="0.1.0",
    description=(
        "What sensor data do we need to train an imitation-learning AV motion "
        "planner? A JAX research codebase."
    ),
    # configs/ ships too: the library reads configs/base.py to resolve saved
    # run configs and sweep presets; experiments/ so that
    # `python -m experiments.NAME` works from any folder.
    packages=setuptools.find_packages(
        include=[
            "avplan_jax",
            "avplan_jax.*",
            "configs",
            "configs.*",
            "experiments",
        ]
    ),
    python_requires=">=3.10",
    install_requires=INSTALL_REQUIRES,
    # `pip install -e .[beam]`: record building as an Apache Beam pipeline
    # (data/beam_ingest.py, experiments/ingest.py --beam_options).
    extras_require={
        "test": TEST_REQUIRES,
        "beam": BEAM_REQUIRES,
        "cluster": CLUSTER_REQUIRES,
        "notebooks": NOTEBOOKS_REQUIRES,
        "tensorboard": TENSORBOARD_REQUIRES,
    },
)
