"""Parameter sweeps and Monte-Carlo runs of the closed loop, as labelled datasets that reload and resume.

``sweep(config, out=None)`` runs the Cartesian product of a grid of ``scenario()`` overrides, over one
or several horizons, with ``samples`` Monte-Carlo draws per grid point, and returns an
``xarray.Dataset``: one dimension per grid key (plus ``scenario`` when several are named, then
``horizon`` and ``sample``), every metric of ``run_metrics`` as a data variable, the drawn values as
``mc_<name>``, and the config, seed, versions, dtype and device as attributes.

How it runs:

* Runs are grouped by their static shape, ``(horizon, steps, prediction)`` with ``steps =
  round(duration / ts)`` and ``prediction`` the NMPC's model structure (``"stock"``,
  ``"lag_aware"``, ``"ground_effect"``): one compiled batch per group, so every lane simulates
  ``duration`` seconds whatever its ``ts``, and controllers with different models share a sweep.
* A group runs ``chunk`` runs at a time, in one vmapped call (sharded over the local devices as
  ``simulate_batch`` does); the last chunk of a group is padded with copies of its last run, so each
  group compiles once and every chunk computes the same bits however the sweep was interrupted.
* With ``out``, each chunk is written atomically (temporary file, then ``os.replace``) as soon as it
  finishes; a rerun with the same ``out`` loads the chunks that exist and runs the rest, and the
  result equals that of an uninterrupted run. A directory that holds a different config, another
  command's run or other files is refused unless ``force=True``, which deletes its contents
  (``quadjax.rundir``: ``run.json`` names the run). The dataset is written as ``out/results.nc``
  (netCDF4 via h5netcdf) and reloaded by ``load_sweep(out)``.
* With ``client`` (a ``dask.distributed.Client``) the chunks are tasks on its cluster
  (``compute_chunk``: the same code, the same lanes); this process still writes every chunk, the
  manifest and the dataset, so a cluster sweep and a local one resume each other and give the same
  dataset. A chunk whose worker dies is run again; each chunk is written once.
* More than ``MAX_RUNS`` runs, or an estimated memory above 80 % of the machine's, is refused
  before anything is enumerated unless ``allow_large=True`` (``check_size``); scenarios are built
  one chunk at a time.
* Monte-Carlo draws are ``jax.random`` draws from ``fold_in(PRNGKey(seed), sample)`` (``paired =
  true``, the default: every grid point sees the same ``samples`` perturbations, so differences
  between grid points are paired comparisons) or ``fold_in(PRNGKey(seed), run_index)`` (``paired =
  false``), then folded with a hash of the variable's name. Chunking and sharding never change them.
* A lane that crashes or diverges is a value of ``outcome`` (``STATUS``), never a failed sweep. A
  bad config raises ``ValueError`` / ``TypeError`` naming the key before anything is compiled.

The package, by what each module owns (``quadjax.sweeps`` re-exports the public names):

* ``config``: the TOML / dict schema, ``SweepConfig``, ``Draw``, ``parse_config``, ``load_table``,
  ``base_value``, ``PREDICTIONS``;
* ``weights``: ``TUNABLE`` and ``load_weights`` (a ``tuned.json``, the ``weights`` key);
* ``plan``: ``run_table``, the draws, the groups and chunks, ``check_size`` and the estimates;
* ``run``: ``sweep``, ``compute_chunk`` (a chunk's compiled call, here or on a Dask worker);
* ``store``: the chunk files, ``sweep.json``, the dataset, ``results.nc`` and ``load_sweep``.

Dependencies point one way, ``config -> plan -> run``, ``store`` beside them; none imports
``quadjax.tuning`` (which imports ``config`` and ``weights``).
"""

# the names of ``__all__`` and the other public names of the module this package was (``X as X``:
# re-exported on purpose)
from .config import DISTRIBUTIONS, Draw, SweepConfig, parse_config
from .config import FLEET_NAMES as FLEET_NAMES
from .config import PREDICTIONS as PREDICTIONS
from .config import SEED_MAX as SEED_MAX
from .config import SWEEP_SIM_KEYS as SWEEP_SIM_KEYS
from .config import base_value as base_value
from .config import load_table as load_table
from .config import sweep_inputs as sweep_inputs
from .plan import MAX_RUNS, check_size, estimate_memory, estimate_seconds, run_table
from .run import CHUNK_RETRIES as CHUNK_RETRIES
from .run import FLEET_METRIC_NAMES as FLEET_METRIC_NAMES
from .run import FLEET_VEHICLE_METRICS as FLEET_VEHICLE_METRICS
from .run import compile_cache_options as compile_cache_options
from .run import compute_chunk as compute_chunk
from .run import fleet_lane_metrics as fleet_lane_metrics
from .run import sweep
from .store import load_sweep

__all__ = [
    "SweepConfig",
    "Draw",
    "parse_config",
    "sweep",
    "load_sweep",
    "run_table",
    "estimate_memory",
    "estimate_seconds",
    "check_size",
    "MAX_RUNS",
    "DISTRIBUTIONS",
]
