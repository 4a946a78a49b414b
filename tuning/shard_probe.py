"""The tuner's sp gradient on one XLA device against its batch split over two (docs/performance.md,
"The second core: the training batch over two devices"). A probe, not the tuner's code:

    python tuning/shard_probe.py 1 plain 30        # one device, as `legjax.tune` runs today
    python tuning/shard_probe.py 2 shard_map 30    # two host devices, batch_metrics under jax.shard_map

It builds sp's default training objective at horizon T (the realistic batch of 8, reverse mode),
evaluates it at the committed gains (experiments/tuning/sp_realistic/gains.json), and prints the
first call's seconds (compile included, no persistent cache), the median of 5 further calls and
the gradient's first entries.
"""

import sys, time, statistics
devices, mode, T = int(sys.argv[1]), sys.argv[2], float(sys.argv[3])
from legjax._cli import start_jax
start_jax(host_devices=devices, cache=False)
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, PartitionSpec as P
import legjax.tuning.objective as O
from legjax.tuning.options import TuneOptions
from legjax.tuning.batches import train_batch
if mode == "shard_map":
    mesh = Mesh(np.array(jax.devices()), ("b",))
    plain = O.batch_metrics
    def sharded(config, params, keys, checkpoint=None):
        f = jax.shard_map(lambda p, k: plain(config, p, k, checkpoint), mesh=mesh, in_specs=(P(), P("b")), out_specs=P("b"), check_vma=False)
        return f(params, keys)
    O.batch_metrics = sharded
options = TuneOptions.recommended("sp")
config, params = options.setup(T)
space = options.space()
train = train_batch(options, params)
one = jnp.asarray(1.0)
obj = O.make_objective(config, params, space, train, O.Weights(*options.weights), O.Normalisers(one, one, one), "reverse")
from legjax.gains import gains_from_dict
from legjax.io import load_gains_file
phi = space.encode(gains_from_dict("sp", load_gains_file("experiments/tuning/sp_realistic/gains.json", "sp"), config.order))
t0 = time.perf_counter(); out = obj(phi); jax.block_until_ready(out); first = time.perf_counter() - t0
ts = []
for _ in range(5):
    t0 = time.perf_counter(); out = obj(phi); jax.block_until_ready(out); ts.append(time.perf_counter() - t0)
g = np.asarray(out[0])
print(f"devices={devices} {mode} T={T}: first {first:.2f} s, run median {statistics.median(ts):.3f} s", g.ravel()[:4], float(out[1]["loss"]) if isinstance(out[1], dict) and "loss" in out[1] else "")
