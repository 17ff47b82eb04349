"""scripts/physics_cost.py: what it replays is the study's own physics, bit for bit."""

from saps_mjx.scenes import get_scene
from tests.helpers import BATCH_STUDY, load_script

physics_cost = load_script("physics_cost")


def test_replayed_control_steps_end_where_the_rollout_did():
    scene = get_scene(BATCH_STUDY.scene)  # the study test_run compiles for: its programs are cached
    pairs = physics_cost.sample_pairs(BATCH_STUDY, max_pairs=24)
    assert 0 < len(pairs) <= 24 + physics_cost.PAIRS_PER_CALL
    visited = physics_cost.replay(scene.model, pairs, scene.n_substeps)
    assert visited["replays_equal_to_rollout"] == f"{len(pairs)} of {len(pairs)}"
    assert visited["substeps"] == len(pairs) * scene.n_substeps and visited["us_per_substep"] > 0
    assert visited["by_stage_us"]["step"] >= visited["by_stage_us"]["forward"] > 0
    rest = physics_cost.replay(scene.model, physics_cost.resting(scene, control_steps=3), scene.n_substeps)
    assert rest["replays_equal_to_rollout"] == "30 of 30" and rest["contacts_mean"] > 0
