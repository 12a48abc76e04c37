"""
The quadruped's reset and its per-step metrics checked against MuJoCo's own data: the reset noise, where the
robot stands at reset (flat and rough), what carries it on rough ground, the deviation penalties' reference
pose, the energy, the info keys, the observation layout's defaults, the Euler angles at gimbal lock, and huge
actions. Written to kill the mutants that benchmarks/mutation.py found alive (benchmarks/results/mutation/summary.md).
"""

import math

import mujoco
import numpy as np
import pytest

import quadruped_env
from quadruped_env.gaits import open_loop_trot
from quadruped_env.observation import (
    OBSERVATION_PARTS,
    OBSERVATION_SIZE,
    observation_parts,
    observation_structure,
    roll_pitch_yaw,
)
from quadruped_env.terrain import HFIELD_NAME

LEGS = ("fl", "fr", "rl", "rr")
FOOT_RADIUS = 0.02  # m, assets/quadruped.xml
SPAWN_CLEARANCE = 0.005  # m, README: the robot is dropped from 5 mm above the ground under its feet


def foot_bottoms(env) -> list[float]:
    return [float(env.data.geom(f"{leg}_foot").xpos[2]) - FOOT_RADIUS for leg in LEGS]


def test_reset_perturbs_every_joint_angle_and_velocity_independently_within_the_noise_scale():
    noise = 0.1
    env = quadruped_env.QuadrupedEnv(reset_noise_scale=noise)
    angles, velocities = [], []
    for seed in range(20):
        env.reset(seed=seed)
        angles.append(env.data.qpos[7:] - env.init_qpos[7:])
        velocities.append(env.data.qvel[6:] - env.init_qvel[6:])
    for deviation in (np.array(angles), np.array(velocities)):
        assert deviation.shape == (20, 8)
        assert np.abs(deviation).max() <= noise
        assert deviation.min() < -noise / 2 and deviation.max() > noise / 2  # both ways, across the range
        assert np.ptp(deviation, axis=1).min() > 0  # each joint its own draw, not one shared offset


def test_on_flat_ground_the_lowest_foot_starts_the_spawn_clearance_above_the_floor():
    env = quadruped_env.QuadrupedEnv(reset_noise_scale=0.0)
    env.reset(seed=0)
    assert min(foot_bottoms(env)) == pytest.approx(SPAWN_CLEARANCE, abs=1e-9)


@pytest.mark.parametrize("cell_size", [0.1, 0.025])
def test_on_rough_ground_no_foot_starts_below_the_field_under_it(cell_size):
    # on fine cells the ground is looked at only around each foot: it must be the foot's own (x, y)
    env = quadruped_env.QuadrupedEnv(
        terrain="rough", terrain_amplitude=0.08, terrain_cell_size=cell_size, reset_noise_scale=0.0
    )
    hfield = env.model.geom(HFIELD_NAME).id
    offsets = np.linspace(-FOOT_RADIUS, FOOT_RADIUS, 5)

    def field_under(x: float, y: float) -> float:
        return 1.0 - mujoco.mj_rayHfield(env.model, env.data, hfield, np.array([x, y, 1.0]), np.array([0.0, 0.0, -1.0]))

    for seed in range(15):
        env.reset(seed=seed)
        for leg, bottom in zip(LEGS, foot_bottoms(env), strict=True):
            x, y, _ = env.data.geom(f"{leg}_foot").xpos
            under = max(field_under(x + dx, y + dy) for dx in offsets for dy in offsets)
            assert bottom >= under, (seed, leg)


@pytest.mark.parametrize("leg", LEGS)
def test_a_stone_under_one_foot_lifts_the_robot_above_it(leg, monkeypatch):
    flat = quadruped_env.QuadrupedEnv(reset_noise_scale=0.0)
    flat.reset(seed=0)
    x, y, _ = flat.data.geom(f"{leg}_foot").xpos  # where the foot stands at reset, from MuJoCo

    def one_stone(layout, rng):
        heights = np.zeros((layout.nrow, layout.ncol))
        heights[round((y + layout.half_extent_y) / layout.cell_size), round((x - layout.x_min) / layout.cell_size)] = 0.05
        return heights

    monkeypatch.setattr(quadruped_env.quadruped, "rough_terrain_heights", one_stone)
    env = quadruped_env.QuadrupedEnv(terrain="rough", terrain_amplitude=0.05, terrain_cell_size=0.02, reset_noise_scale=0.0)
    env.reset(seed=0)
    assert env.data.geom(f"{leg}_foot").xpos[2] - FOOT_RADIUS >= 0.05  # on the stone, not inside it


def test_on_rough_ground_the_height_field_carries_the_robot():
    env = quadruped_env.QuadrupedEnv(terrain="rough")
    env.reset(seed=0)
    assert env.model.hfield(HFIELD_NAME).nrow == env.terrain_layout.nrow  # the renderers find the field by name
    for _ in range(50):
        env.step(np.zeros(8))
    hfield = env.model.geom(HFIELD_NAME).id
    touching = {int(g) for contact in env.data.contact[: env.data.ncon] for g in (contact.geom1, contact.geom2)}
    assert hfield in touching


def test_energy_is_the_actuators_mechanical_work_since_reset():
    env = quadruped_env.QuadrupedEnv()
    env.reset(seed=0)
    control_dt = env.frame_skip * env.model.opt.timestep
    energy = 0.0
    for k in range(30):
        _, _, _, _, info = env.step(open_loop_trot(k * 0.02))
        power = np.abs(env.data.actuator_force * env.data.actuator_velocity).sum()  # |tau * qdot| per actuator
        energy += power * control_dt
        assert info["energy"] == pytest.approx(energy, rel=1e-9)
    assert energy > 0.1


def test_deviation_penalties_are_measured_from_the_pose_at_reset():
    env = quadruped_env.QuadrupedEnv()
    env.reset(seed=0)
    y0, z0 = float(env.data.qpos[1]), float(env.data.qpos[2])
    for k in range(30):
        _, _, _, _, info = env.step(open_loop_trot(k * 0.02))
        y, z = float(env.data.joint("root").qpos[1]), float(env.data.joint("root").qpos[2])
        assert info["reward_y_deviation"] == pytest.approx(-5.0 * abs(y - y0), rel=1e-9, abs=1e-12)
        assert info["reward_z_deviation"] == pytest.approx(-10.0 * abs(z - z0), rel=1e-9, abs=1e-12)
        assert (info["x_position"], info["y_position"]) == (float(env.data.qpos[0]), y)


def test_reset_info_holds_every_metric_at_zero():
    env = quadruped_env.QuadrupedEnv()
    _, info = env.reset(seed=0)
    assert info == {"x_distance": 0.0, "forward_velocity": 0.0, "fell": False, "energy": 0.0, "physics_diverged": False}


def test_a_blow_up_on_the_first_step_reports_nothing_walked_or_spent():
    env = quadruped_env.QuadrupedEnv()
    env.reset(seed=0)
    qvel = env.data.qvel.copy()
    qvel[:] = 1e30
    env.set_state(env.data.qpos.copy(), qvel)
    _, _, terminated, _, info = env.step(np.zeros(8))
    assert info["physics_diverged"] and terminated
    assert info["x_distance"] == 0.0 and info["energy"] == 0.0


def test_the_observation_layout_defaults_to_the_papers_48_numbers():
    assert observation_parts() == OBSERVATION_PARTS
    structure = observation_structure()
    assert list(structure) == [name for name, _ in OBSERVATION_PARTS]
    assert structure["previous_joint_angles"].stop == OBSERVATION_SIZE == 48


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pitch_at_gimbal_lock_is_a_right_angle(sign):
    # a unit quaternion pitched by +-90 degrees, whose 2 (w y - z x) rounds to just beyond +-1
    w = math.cos(math.pi / 4)
    _, pitch, _ = roll_pitch_yaw([w, 0.0, sign * w, 0.0])
    assert pitch == sign * math.pi / 2


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_huge_but_finite_action_is_clipped_not_refused():
    huge, clipped = quadruped_env.QuadrupedEnv(), quadruped_env.QuadrupedEnv()
    huge.reset(seed=0)
    clipped.reset(seed=0)
    observation, _, _, _, info = huge.step(np.full(8, 1e308))  # its sum overflows to inf; every element is finite
    np.testing.assert_array_equal(observation, clipped.step(np.full(8, 0.7))[0])  # the box's upper limit
    assert not info["physics_diverged"]
