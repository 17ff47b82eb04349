"""MJX's continuous batching (StreamedRollout) and its slot count from memory, without MJX physics:
a stand-in physics and controller whose episodes end at a key-dependent step, so the scheduler's
masks, latching and refills compile in a second. (The real MJX program is checked end to end in
test_mjx_devices.py.)"""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from saps_mjx.backends.base import slots_for_memory
from saps_mjx.backends.mjx_backend import StreamedRollout, segment_length, where_rows
from saps_mjx.backends.slots import TAIL_SLOTS

HORIZON = 10  # control steps; the stand-in's episodes last 2-12 of them, so some run to the horizon


@struct.dataclass
class FakeMetrics:
    done: jax.Array


@struct.dataclass
class FakeState:
    count: jax.Array
    total: jax.Array
    metrics: FakeMetrics


@struct.dataclass
class FakeData:
    sensordata: jax.Array


class FakeController:
    """Counts steps and sums what it observes until done, after 2 + key % 11 steps; like the real
    controller, its results no longer change once it is done."""

    def init(self, spec, sensordata):
        return FakeState(count=jnp.int32(0), total=sensordata[0], metrics=FakeMetrics(done=jnp.bool_(False)))

    def step(self, spec, state, sensordata):
        live = ~state.metrics.done
        count = state.count + live
        total = state.total + jnp.where(live, sensordata[0] * 0.1, 0.0)
        done = state.metrics.done | (count >= 2 + spec.key[1] % 11)
        return FakeState(count=count, total=total, metrics=FakeMetrics(done=done)), sensordata * 1.01 + 0.5

    def finish(self, spec, state, sensordata):
        return {"steps": state.count, "total": jnp.where(state.metrics.done, state.total, state.total + sensordata[1])}


def fake_backend():
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:1]), ("episodes",))
    # Small arguments for sin and cos (a raw uint32 key gave ~4e6 rad, where XLA's sin depends on how
    # the program is vectorised, not on the scheduler under test).
    scene = types.SimpleNamespace(reset=lambda key, variant: variant + (key[0] % 1000) * 1e-3)
    blank = lambda init: FakeData(sensordata=init)
    forward = lambda d: FakeData(sensordata=jnp.sin(d.sensordata))  # elementwise: one episode or a batch
    step = lambda d, cmd: FakeData(sensordata=jnp.cos(d.sensordata) + 0.1 * cmd)
    return types.SimpleNamespace(
        scene=scene, n_devices=1, devices=jax.devices()[:1],
        sharding=jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("episodes")),
        blank_data=blank, blank_batch=jax.vmap(blank), forward_batch=forward,
        where_data=lambda mask, new, old: jax.tree.map(lambda n, o: where_rows(mask, n, o), new, old),
        physics_steps=step, exportable=True, physics_parts=lambda: None, retired=lambda data, rows: None,
        physics_stats=dict)


def fake_specs(n: int):
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(jnp.arange(n))
    return types.SimpleNamespace(key=keys, variant=jnp.linspace(0.0, 1.0, n)[:, None] * jnp.ones(3))


def fixed_scan(backend, controller, specs):
    """The former fixed-shape rollout: every episode runs the whole horizon, results at its end; the
    batch axis inside the scan, as the streamed program has it (XLA may round a vmapped scan's
    arithmetic otherwise in the last bit)."""
    padded = EpisodeLike(**jax.tree.map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], TAIL_SLOTS, 0)]), vars(specs)))

    def run(specs):
        start = jax.vmap(lambda key, variant: backend.blank_data(backend.scene.reset(jax.random.fold_in(key, 0), variant)))
        d = backend.forward_batch(start(specs.key, specs.variant))
        state = jax.vmap(controller.init)(specs, d.sensordata)

        def body(carry, _):
            d, state = carry
            state, cmd = jax.vmap(controller.step)(specs, state, d.sensordata)
            return (backend.physics_steps(d, cmd), state), None

        (d, state), _ = jax.lax.scan(body, (d, state), None, length=HORIZON)
        return jax.vmap(controller.finish)(specs, state, d.sensordata)
    return jax.device_get(jax.jit(run)(padded))


def stream_all(run, specs, block: int, n_ids: int) -> dict:
    """``{episode: results}`` of ``n_ids`` episodes of ``specs`` streamed in blocks of ``block``."""
    blocks = [(EpisodeLike(key=specs.key[s:s + block], variant=specs.variant[s:s + block]),
               np.arange(s, min(s + block, n_ids))) for s in range(0, n_ids, block)]
    out = {}
    for ids, res in run.stream(blocks):
        for j, i in enumerate(ids.tolist()):
            assert i not in out
            out[i] = {f: v[j] for f, v in res.items()}
    return out


def streamed_rollout(be, ctl, specs):
    run = StreamedRollout(be, ctl, HORIZON)
    run.segment = 4  # shorter than the horizon, which it does not divide
    run.compile_for(3, jax.tree.map(lambda x: x[0], EpisodeLike(key=specs.key, variant=specs.variant)))
    return run


@pytest.fixture(scope="module")
def streamed():
    """8 episodes through 3 slots, fed as blocks of 3 specs (the last block 2 episodes + 1 padding);
    references: each block alone through the same slots (no refills), and the fixed-length scan."""
    be, ctl = fake_backend(), FakeController()
    specs = fake_specs(9)
    run = streamed_rollout(be, ctl, specs)
    out = stream_all(run, specs, 3, 8)
    alone = {}
    for s in range(0, 8, 3):
        part = types.SimpleNamespace(key=specs.key[s:s + 3], variant=specs.variant[s:s + 3])
        alone.update({s + i: r for i, r in stream_all(streamed_rollout(be, ctl, specs), part, 3,
                                                      min(3, 8 - s)).items()})
    return run, out, alone, fixed_scan(be, ctl, specs)


@struct.dataclass
class EpisodeLike:
    key: jax.Array
    variant: jax.Array


def test_streamed_slots_give_the_same_numbers_wherever_and_whenever_an_episode_runs(streamed):
    """Every episode of the grid comes back once, bit for bit as when its block ran alone through the
    same slots, though it ran in another slot, started at another time (a refill) and ended before
    the horizon; and with the fixed-length scan's numbers (to rounding: XLA may fuse the two
    programs' arithmetic differently)."""
    _, out, alone, fixed = streamed
    assert sorted(out) == sorted(alone) == list(range(8))  # the block's padding row was never run
    lengths = [int(out[i]["steps"]) for i in range(8)]
    assert min(lengths) < HORIZON and HORIZON in lengths  # some ended early, some ran to the horizon
    for i in range(8):
        for field, value in out[i].items():
            assert value == alone[i][field], (i, field)
            np.testing.assert_allclose(value, fixed[field][i], rtol=1e-6, err_msg=f"{i} {field}")


def test_slots_are_refilled_between_segments(streamed):
    """A slot takes the next episode at the first segment's end after its episode ended: as many
    segments as a greedy schedule at segment granularity needs, each stepping every usable slot."""
    run, out, _, _ = streamed
    seg = run.segment
    free_at = [0] * 3
    for i in range(8):  # an episode of s steps (found done at its last) holds a slot ceil(s / seg) segments
        k = free_at.index(min(free_at))
        free_at[k] += -(-int(out[i]["steps"]) // seg)
    assert run.stepped_slot_steps == max(free_at) * seg * 3
    assert run.stats()["slots"] == 3 + TAIL_SLOTS


def test_segments_split_the_horizon_evenly():
    assert segment_length(240) == 12 and segment_length(10) == 10 and segment_length(10, 4) == 4
    assert segment_length(25) == 9 and 3 * 9 >= 25  # the fewest segments that cover it, as equal as can be
    for horizon in (1, 7, 12, 13, 97, 360):
        seg = segment_length(horizon)
        assert seg <= 12 and -(-horizon // seg) * seg - horizon < -(-horizon // seg)


def test_slots_for_memory():
    gib = 2**30
    assert slots_for_memory(10 * gib, 1e6, 10**9, headroom=0.5) == 5 * gib // 10**6 // 128 * 128
    assert slots_for_memory(10 * gib, 1e6, 3000) == 3000 // 128 * 128  # never more than the work left
    assert slots_for_memory(10 * gib, 1e6, 3000, waves=8) == 256  # every slot gets 8 episodes or more
    assert slots_for_memory(10 * gib, 1e6, 10**9, tail=32) == (10 * gib // 10**6 - 32) // 128 * 128
    assert slots_for_memory(100e6, 1e6, 10**9) == 100  # under one quantum: what fits
    assert slots_for_memory(1e5, 1e6, 10**9) == 1  # at least one slot
    with pytest.raises(ValueError, match="bytes_per_episode"):
        slots_for_memory(1e9, 0, 10)
