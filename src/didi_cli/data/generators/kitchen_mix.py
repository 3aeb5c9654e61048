"""Label-free Franka Kitchen data: scripted episodes that each do an ordered run of a few
of the seven subtasks (``TASKS``; by default 2 or 3 of five, see ``RELIABLE_TASKS``).

The controller is differential inverse kinematics (mink, on its own MjData copy of the
kitchen's model, set from the observation each step): a frame task pulls the
``end_effector`` site towards a carrot that walks along the current phase's path of
poses, a posture task keeps the arm near its reset configuration, and the joint limits
bound the solution. The IK joint velocity becomes the env's action (velocity / 2, the
env's scale), plus a small integral term: the arm's position servos sag under gravity by
about a centimetre, and the integral takes that out.

Each subtask is a short script of phases planned from the state it starts in: approach
its handle, knob, switch or the kettle's handle, grasp (or, for the light switch, push),
move along the motion that completes it until the env's check says it is done, let go,
back off, and move the arm's joints straight back to the start's, so that the next
subtask starts as from a reset. The motion of an articulated part is the path its site
takes as the part's joint moves to its target, found by forward kinematics, so the
gripper follows the door's arc or the knob's turn rather than a hand-tuned line.
Episodes start from didi's seeded reset, spread further; action noise is drawn per
episode.
Every episode kept completes its subtasks by the env's own check (``completions``);
an episode that does not is drawn again, and the share that succeed at the first try
is the generator's success rate (``KitchenMixStats``).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np
import numpy.typing as npt
from pydantic import Field, model_validator

from didi_cli.config import Config
from didi_cli.data.episodes import Episodes, EvalLabels, from_episode_list
from didi_cli.envs.kitchen import (
    EPISODE_STEPS,
    KITCHEN_ID,
    STEP_SECONDS,
    TASKS,
    completions,
    state_of,
)

F64Array = npt.NDArray[np.float64]
Range = tuple[float, float]

ARM = slice(0, 7)  # the arm's joints in qpos, qvel and the action; 7 and 8 are the fingers
OPEN, CLOSED = 1.0, -1.0  # finger velocity commands
_INTEGRAL_GAIN = 0.5  # share of the IK step added to the servo-sag correction each step
_INTEGRAL_LIMIT = 0.05  # rad: the most the correction may add to a joint's target
_ROTATION_LENGTH = 0.1  # m of path per radian of turning, so pure turns advance too
_HOME_SPEED = 0.16  # rad a step: the fastest joint of the move home (the most the env allows)
# the posture task's pull on the arm's joints: at 0.1 it fights the hand's task and the
# knobs, the light switch and the microwave fail; so weak, the redundant joints drift
# (up to 2.5 rad over a subtask), which the move home in joint space undoes
_POSTURE_COST = 1e-2
_HOME_TOLERANCE = 0.1  # rad: home, closely enough for the next approach
# the subtasks drawn by default: the kettle and the hinge cabinet have scripts (below) but
# do not complete reliably (the hinge door slips out of the hand at about 0.5 rad of the
# 1.15 needed; the kettle's carry brushes the bottom burner's knob and the hand's turn
# back from pointing down is slow), so they are only drawn when named
RELIABLE_TASKS: tuple[str, ...] = (
    "microwave",
    "light switch",
    "slide cabinet",
    "bottom burner",
    "top burner",
)


class KitchenMixConfig(Config):
    """Settings of the kitchen-mix generator."""

    episodes: int = Field(default=560, gt=0, description="episodes (all complete)")
    seed: int = Field(default=0, description="random seed (the same seed, the same arrays)")
    tasks: tuple[str, ...] = Field(
        default=RELIABLE_TASKS, description="the subtasks episodes draw from (names of TASKS)"
    )
    subtasks: tuple[int, int] = Field(
        # 4 do not fit: a subtask takes 70-120 steps (the slide cabinet and the microwave
        # most), and an episode 280
        default=(2, 3),
        description="range of the number of subtasks per episode",
    )
    action_noise: Range = Field(
        default=(0.0, 0.05), description="range the per-episode action noise std is drawn from"
    )
    start_noise: float = Field(
        default=0.02, ge=0.0, le=0.1, description="spread (rad) of the arm's start joints"
    )
    settle_steps: int = Field(default=4, ge=0, description="steps kept after the last subtask")
    max_steps: int = Field(
        default=EPISODE_STEPS, gt=10, le=EPISODE_STEPS, description="longest episode"
    )
    max_tries: int = Field(
        default=20, gt=0, description="draws per episode before the generator gives up"
    )

    @model_validator(mode="after")
    def _check(self) -> Self:
        unknown = sorted(set(self.tasks) - set(TASKS))
        if unknown or not self.tasks:
            raise ValueError(f"tasks must be names of {list(TASKS)}; unknown: {unknown}")
        low, high = self.subtasks
        if not 1 <= low <= high <= len(self.tasks):
            raise ValueError("subtasks must be (low, high) with 1 <= low <= high <= len(tasks)")
        low_noise, high_noise = self.action_noise
        if not 0.0 <= low_noise <= high_noise <= 0.3:
            raise ValueError("action_noise must be (low, high) with 0 <= low <= high <= 0.3")
        return self


@dataclass(frozen=True)
class Pose:
    """A pose of the end effector (or of a site): position (3,) and rotation (3, 3)."""

    pos: F64Array
    rot: F64Array

    def moved(self, offset: npt.ArrayLike, local: bool = False) -> Pose:
        """This pose shifted by ``offset``: in world axes, or in its own axes if ``local``."""
        shift = np.asarray(offset, dtype=np.float64)
        return Pose(self.pos + (self.rot @ shift if local else shift), self.rot)


def _rotation(columns: tuple[tuple[float, float, float], ...]) -> F64Array:
    return np.array(columns, dtype=np.float64).T


# the end effector's axes: z points from the hand out between the fingers, y is the
# fingers' opening direction. Forward: pointing into the kitchen (+y), fingers opening
# sideways (x), as at reset. Down: pointing at the floor, fingers opening front-back.
FORWARD = _rotation(((0, 0, 1), (1, 0, 0), (0, 1, 0)))
DOWN = _rotation(((-1, 0, 0), (0, 1, 0), (0, 0, -1)))
# the grasp's rotation in a handle site's frame: a handle's site has y into the part (its
# front face is -y, towards the arm) and z up, as in the parts' model files; a knob's
# site has z along its axis, out towards the arm, and y along its grip bar
HANDLE_GRASP = _rotation(((0, 0, 1), (1, 0, 0), (0, 1, 0)))
KNOB_GRASP = _rotation(((0, 1, 0), (1, 0, 0), (0, 0, -1)))


@dataclass(frozen=True)
class Phase:
    """One stretch of a subtask: the end effector walks along ``path`` (after the pose it
    starts from) with the fingers commanded ``grip``, at ``speed`` metres a step, and
    stays at the end for ``hold`` steps once within ``tolerance``; ``steps`` bounds it.
    The carrot waits while the hand lags it by more than ``lead``: in free space the hand
    may trail far, at a part it must stay close or it lets go."""

    path: tuple[Pose, ...]
    grip: float
    speed: float = 0.035
    hold: int = 0
    tolerance: float = 0.015
    steps: int = 40
    lead: float = 0.05
    # the phase is over once this holds of the observation (for ``hold`` steps), wherever
    # the carrot is: a pushed or turned part lags the hand, and the script waits for it
    until: Callable[[F64Array], bool] | None = None
    home: bool = False  # a straight move of the arm's joints to the start's (path unused)


@dataclass
class _Track:
    """A phase under way: its path from the start pose, the lengths along it, the carrot."""

    poses: list[Pose]
    lengths: F64Array
    turns: list[F64Array]  # per segment: the rotation vector from one pose to the next
    s: float = 0.0
    held: int = 0
    steps: int = 0

    @classmethod
    def start(cls, here: Pose, phase: Phase) -> _Track:
        import mink

        poses = [here, *phase.path]
        turns, lengths = [], [0.0]
        for a, b in itertools.pairwise(poses):
            turn = np.asarray(
                (mink.SO3.from_matrix(a.rot).inverse() @ mink.SO3.from_matrix(b.rot)).log()
            )
            turns.append(turn)
            step = float(np.linalg.norm(b.pos - a.pos)) + _ROTATION_LENGTH * float(
                np.linalg.norm(turn)
            )
            lengths.append(lengths[-1] + step)
        return cls(poses, np.asarray(lengths), turns)

    def target(self) -> Pose:
        import mink

        i = int(
            np.clip(np.searchsorted(self.lengths, self.s, side="right") - 1, 0, len(self.turns) - 1)
        )
        span = self.lengths[i + 1] - self.lengths[i]
        t = 1.0 if span <= 0 else float(np.clip((self.s - self.lengths[i]) / span, 0.0, 1.0))
        a, b = self.poses[i], self.poses[i + 1]
        rot = a.rot @ mink.SO3.exp(t * self.turns[i]).as_matrix()
        return Pose(a.pos + t * (b.pos - a.pos), rot)

    def advance(self, here: Pose, phase: Phase, obs: F64Array) -> bool:
        """Moves the carrot on (unless the end effector lags it); whether the phase is over."""
        self.steps += 1
        end = float(self.lengths[-1])
        if float(np.linalg.norm(here.pos - self.target().pos)) < phase.lead:
            self.s = min(self.s + phase.speed, end)
        if phase.until is not None:
            if phase.until(obs):
                self.held += 1
        elif (
            self.s >= end and float(np.linalg.norm(here.pos - self.poses[-1].pos)) < phase.tolerance
        ):
            self.held += 1
        return self.held > phase.hold or self.steps >= phase.steps


class ArmController:
    """Differential IK for the kitchen's arm on its own copy of the model's data."""

    def __init__(self, model: Any, home_qpos: F64Array) -> None:
        import mink

        self.mink = mink
        self.configuration = mink.Configuration(model)
        self.hand = mink.FrameTask(
            "end_effector", "site", position_cost=1.0, orientation_cost=1.0, lm_damping=0.1
        )
        # a weak pull to the reset configuration settles the arm's redundant joint; the
        # parts' joints cost nothing (the hand's task does not move them anyway)
        cost = np.zeros(model.nv)
        cost[:9] = _POSTURE_COST
        self.posture = mink.PostureTask(model, cost=cost)
        self.posture.set_target(home_qpos)
        self.home_qpos = home_qpos[ARM].copy()
        self.limits = [mink.ConfigurationLimit(model)]
        self.correction = np.zeros(7)

    def observe(self, obs: F64Array) -> Pose:
        """Sets the IK's state to the observation's; the end effector's pose."""
        self.configuration.update(state_of(obs)[0])
        return self.site("end_effector")

    def site(self, name: str) -> Pose:
        data = self.configuration.data.site(name)
        return Pose(data.xpos.copy(), data.xmat.reshape(3, 3).copy())

    def site_at(self, name: str, qpos: F64Array) -> Pose:
        """The site's pose with the model at ``qpos`` (forward kinematics; the IK's state is
        restored)."""
        here = self.configuration.q.copy()
        self.configuration.update(qpos)
        pose = self.site(name)
        self.configuration.update(here)
        return pose

    def home_action(self, obs: F64Array) -> F64Array | None:
        """The env action (9,) that moves the arm's joints straight towards the start's, or
        None once they are there. Going home in joint space, not the hand's, undoes the
        drift of the arm's redundant joint, so every subtask starts as from a reset."""
        error = self.home_qpos - obs[ARM]
        largest = float(np.abs(error).max())
        if largest < _HOME_TOLERANCE:
            self.correction[:] = 0.0  # the servo sag at home is the start's, corrected anew
            return None
        action = np.full(9, OPEN)
        action[ARM] = error * min(1.0, _HOME_SPEED / largest) / (2.0 * STEP_SECONDS)
        return np.clip(action, -1.0, 1.0)

    def action(self, target: Pose, grip: float) -> F64Array:
        """The env action (9,) that moves the end effector towards ``target``."""
        self.hand.set_target(
            self.mink.SE3.from_rotation_and_translation(
                self.mink.SO3.from_matrix(target.rot), target.pos
            )
        )
        velocity = self.mink.solve_ik(
            self.configuration,
            [self.hand, self.posture],
            STEP_SECONDS,
            solver="daqp",
            damping=1e-3,
            limits=self.limits,
        )[ARM]
        self.correction = np.clip(
            self.correction + _INTEGRAL_GAIN * velocity * STEP_SECONDS,
            -_INTEGRAL_LIMIT,
            _INTEGRAL_LIMIT,
        )
        action = np.empty(9)
        # the env's position target is the joints plus action * 2 rad/s * dt
        action[ARM] = (velocity * STEP_SECONDS + self.correction) / (2.0 * STEP_SECONDS)
        action[7:] = grip
        return np.clip(action, -1.0, 1.0)


@dataclass(frozen=True)
class Part:
    """An articulated part a subtask moves: the site the hand takes hold of, the model's
    qpos entries it drives and the values it drives them to (past the env's goal where
    that is safe, well inside its 0.3 threshold), the grasp's rotation in the site's
    frame and how far past the site (along the hand's axis) the ``end_effector`` site
    goes: that site lies between the finger pads, whose tips reach 4.7 cm beyond it."""

    site: str
    joints: tuple[int, ...]
    target: tuple[float, ...]
    grasp: F64Array = field(default_factory=lambda: HANDLE_GRASP)
    depth: float = 0.0
    push: F64Array | None = None  # a pushed part: where the fingertips touch, site frame
    speed: float = 0.03  # m a step along the motion
    # the motion is over once the task is done and its joints are past these values: well
    # clear of the threshold, so that letting go does not undo it, but short of
    # ``target``, which the part (lagging the hand) may take long to reach
    finish: tuple[float, ...] = ()


# qpos entries from envs/kitchen.py's _TASK_QPOS; the bottom burner is knob 2 (knob_Joint_2
# turns bottom_left_burner), the top burner knob 4 (knob_Joint_4, top_left_burner)
PARTS: dict[str, Part] = {
    # the door's handle comes towards the arm's base as it opens: the hand, slowly, gets
    # it to about -0.5 (done below -0.45) before the handle slips, so that is the finish
    "microwave": Part(
        "microhandle_site", (22,), (-0.72,), depth=0.02, speed=0.012, finish=(-0.48,)
    ),
    "hinge cabinet": Part("hinge_site2", (21,), (1.45,), finish=(1.3,)),
    "slide cabinet": Part("slide_site", (19,), (0.38,), finish=(0.3,)),
    # a knob lags the hand's turn: the turn goes on past the goal (-0.88, done within
    # -1.18..-0.58), not far past: a held knob may turn fast; over once at -0.75
    "bottom burner": Part(
        "knob2_site", (11,), (-1.0,), grasp=KNOB_GRASP, depth=-0.033, finish=(-0.75,)
    ),
    "top burner": Part(
        "knob4_site", (15,), (-1.0,), grasp=KNOB_GRASP, depth=-0.033, finish=(-0.75,)
    ),
    "light switch": Part(
        "light_site",
        (17,),
        (-0.7,),
        grasp=FORWARD,
        push=np.array([0.035, 0.0, 0.0]),
        finish=(-0.6,),
    ),
}
# the kettle: its handle's site, and where its handle goes (the goal base position of
# envs/kitchen.py's kettle entry plus the handle's height above the base)
KETTLE_SITE = "kettle_site"
KETTLE_GOAL = np.array([-0.23, 0.75, 1.62 + 0.259])
_DRIVE_POINTS = 10  # poses along a part's motion


def plan_subtask(task: str, ctl: ArmController, qpos: F64Array) -> list[Phase]:
    """The phases of ``task`` from the model state ``qpos`` (the arm at its start)."""
    if task == "kettle":
        return _plan_kettle(ctl, qpos)
    part = PARTS[task]
    k, joints, goal = TASKS.index(task), list(part.joints), np.asarray(part.target)

    def hand_at(q: F64Array) -> Pose:
        site = ctl.site_at(part.site, q)
        if part.push is not None:  # the fingertips beside the part, pointing forward
            return Pose(site.pos + site.rot @ part.push, part.grasp)
        return Pose(site.pos, site.rot @ part.grasp).moved((0.0, 0.0, part.depth), local=True)

    start = qpos[joints]
    ahead_sign = np.sign(goal - start)

    def finished(obs: F64Array) -> bool:
        past = (state_of(obs)[0][joints] - np.asarray(part.finish)) * ahead_sign >= 0.0
        return bool(completions(obs)[k]) and bool(past.all())

    motion = []
    for t in np.linspace(0.0, 1.0, _DRIVE_POINTS + 1)[1:]:
        q = qpos.copy()
        q[joints] = start + t * (goal - start)
        motion.append(hand_at(q))
    touch = hand_at(qpos)
    end = motion[-1]
    if part.push is None:
        grip = release = OPEN
        before = touch.moved((0.0, 0.0, -0.1), local=True)  # straight in along the hand
        away = end.moved((0.0, 0.0, -0.1), local=True)
    else:  # the pushing hand stays closed (opening, its fingers would push the part
        # back); the push goes on past the path's end
        grip = release = CLOSED
        before = touch.moved((0.0, -0.1, 0.0))  # in front of the switch, then beside it
        ahead = (end.pos - touch.pos) / max(float(np.linalg.norm(end.pos - touch.pos)), 1e-9)
        motion.append(end.moved(0.04 * ahead))
        away = end.moved((0.0, -0.1, 0.0))
    return [
        Phase((before,), grip, speed=0.06, tolerance=0.02, steps=30, lead=0.12),
        Phase((touch,), grip, speed=0.02, tolerance=0.008, steps=15),
        Phase((touch,), CLOSED, hold=2, tolerance=0.02, steps=5),
        Phase(tuple(motion), CLOSED, speed=part.speed, hold=1, steps=45, until=finished),
        Phase((end,), release, hold=1, tolerance=0.05, steps=3),
        Phase((away,), release, speed=0.06, tolerance=0.03, steps=12, lead=0.12),
        Phase((), OPEN, home=True, steps=30),
    ]


def _plan_kettle(ctl: ArmController, qpos: F64Array) -> list[Phase]:
    """Grasp the kettle's handle from above, lift it, carry it to the top left burner,
    set it down and let go."""
    handle = ctl.site_at(KETTLE_SITE, qpos).pos
    grasp = Pose(handle + np.array([0.0, 0.0, -0.01]), DOWN)
    above = grasp.moved((0.0, 0.0, 0.12))
    lifted = grasp.moved((0.0, 0.0, 0.1))
    place = Pose(KETTLE_GOAL + np.array([0.0, 0.0, 0.005]), DOWN)
    over = place.moved((0.0, 0.0, 0.1))
    return [
        Phase((above,), OPEN, steps=45),
        Phase((grasp,), OPEN, speed=0.02, tolerance=0.008, steps=25),
        Phase((grasp,), CLOSED, hold=3, tolerance=0.02, steps=8),
        Phase((lifted, over), CLOSED, speed=0.025, tolerance=0.02, steps=50),
        Phase((place,), CLOSED, speed=0.015, tolerance=0.015, steps=20),
        Phase((place,), OPEN, hold=2, tolerance=0.05, steps=5),
        Phase((place.moved((0.0, 0.0, 0.12)),), OPEN, tolerance=0.03, steps=20),
        Phase((), OPEN, home=True, steps=30),
    ]


@dataclass(frozen=True)
class EpisodeRecord:
    """One scripted episode: observations (T, 59), actions (T, 9), rewards (T,), modes (T,)
    (the index in TASKS of the subtask under way), and whether every subtask was done."""

    observations: F64Array
    actions: F64Array
    rewards: F64Array
    modes: npt.NDArray[np.int64]
    complete: bool


@dataclass(frozen=True)
class KitchenMixStats:
    """How the generator fared: per subtask, the episodes that drew it and those of them
    that completed it at the first try; the draws retried; the first-try success rate."""

    drawn: dict[str, int]
    completed: dict[str, int]
    first_try: int
    episodes: int
    retries: int

    @property
    def success_rate(self) -> float:
        return self.first_try / self.episodes if self.episodes else 0.0

    def summary(self) -> str:
        per_task = ", ".join(
            f"{task} {self.completed[task]}/{n}" for task, n in self.drawn.items() if n
        )
        return (
            f"kitchen-mix: {self.first_try}/{self.episodes} episodes complete at the first try "
            f"({self.success_rate:.1%}), {self.retries} redrawn; per subtask {per_task}"
        )


def run_episode(
    env: Any,
    order: list[int],
    rng: np.random.Generator,
    noise: float,
    config: KitchenMixConfig,
) -> EpisodeRecord:
    """Scripts one episode doing the subtasks ``order`` (indices in TASKS) in turn."""
    # FrankaKitchen-v1's start (didi's reset is deterministic given the seed), spread
    # further: the model's qpos0 is not it (its arm joints are all zero, stretched up)
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    model = env.unwrapped.kitchen.model
    if config.start_noise:
        start = obs.copy()
        start[ARM] += rng.normal(0.0, config.start_noise, 7)
        obs, _ = env.reset(options={"state": start})
    ctl = ArmController(model, state_of(obs)[0])
    rows: list[F64Array] = []
    actions: list[F64Array] = []
    rewards: list[float] = []
    modes: list[int] = []

    def step(action: F64Array, mode: int) -> Pose:
        nonlocal obs
        action[ARM] = np.clip(action[ARM] + rng.normal(0.0, noise, 7), -1.0, 1.0)
        rows.append(obs)
        actions.append(action)
        modes.append(mode)
        obs, reward, *_ = env.step(action)
        rewards.append(float(reward))
        return ctl.observe(obs)

    here = ctl.observe(obs)
    for k in order:
        for phase in plan_subtask(TASKS[k], ctl, state_of(obs)[0]):
            if phase.home:
                for _ in range(phase.steps):
                    action = ctl.home_action(obs)
                    if action is None or len(rows) >= config.max_steps:
                        break
                    here = step(action, k)
                continue
            track = _Track.start(here, phase)
            while len(rows) < config.max_steps:
                here = step(ctl.action(track.target(), phase.grip), k)
                if track.advance(here, phase, obs):
                    break
        if not completions(obs)[k]:  # a failed subtask fails the episode: stop early
            break
    for _ in range(config.settle_steps):
        if len(rows) >= config.max_steps:
            break
        here = step(ctl.action(here, OPEN), order[-1])
    done = completions(np.asarray(rows[-1]))
    return EpisodeRecord(
        observations=np.asarray(rows),
        actions=np.asarray(actions),
        rewards=np.asarray(rewards),
        modes=np.asarray(modes, dtype=np.int64),
        complete=bool(done[order].all()),
    )


def generate_kitchen_mix(
    config: KitchenMixConfig, progress: Callable[[int, int], None] | None = None
) -> tuple[Episodes, EvalLabels, str]:
    """Runs config.episodes complete scripted episodes (see ``generate_with_stats``); the
    third element is the stats' summary, which fetch-data prints and records."""
    episodes, labels, stats = generate_with_stats(config, progress)
    return episodes, labels, stats.summary()


def generate_with_stats(
    config: KitchenMixConfig, progress: Callable[[int, int], None] | None = None
) -> tuple[Episodes, EvalLabels, KitchenMixStats]:
    """Runs config.episodes scripted episodes, each of an ordered draw of subtasks, every
    one complete by the env's check (a failed draw is drawn again).

    Returns flat Episodes (each closed by a timeout), per-transition labels of the subtask
    under way (names TASKS) and the generator's stats. progress(done, total) is called
    after each kept episode.
    """
    from didi_cli.envs import make

    env = make(KITCHEN_ID)
    pool = [TASKS.index(task) for task in config.tasks]
    seeds = np.random.SeedSequence(config.seed).spawn(config.episodes)
    drawn = dict.fromkeys(TASKS, 0)
    completed = dict.fromkeys(TASKS, 0)
    first_try = retries = 0
    kept: list[EpisodeRecord] = []
    try:
        for i in range(config.episodes):
            rng = np.random.default_rng(seeds[i])
            for attempt in range(config.max_tries):
                count = int(rng.integers(config.subtasks[0], config.subtasks[1] + 1))
                order = [int(k) for k in rng.choice(pool, size=count, replace=False)]
                noise = float(rng.uniform(*config.action_noise))
                record = run_episode(env, order, rng, noise, config)
                if attempt == 0:
                    done = completions(record.observations[-1])
                    for k in order:
                        drawn[TASKS[k]] += 1
                        completed[TASKS[k]] += int(done[k])
                    first_try += int(record.complete)
                if record.complete:
                    break
                retries += 1
            else:
                raise RuntimeError(
                    f"kitchen-mix: episode {i} failed {config.max_tries} draws in a row"
                )
            kept.append(record)
            if progress is not None:
                progress(i + 1, config.episodes)
    finally:
        env.close()
    stats = KitchenMixStats(drawn, completed, first_try, config.episodes, retries)
    episodes = from_episode_list(
        [r.observations for r in kept],
        [r.actions for r in kept],
        [r.rewards for r in kept],
        source=stats.summary(),
    )
    labels = EvalLabels(mode=np.concatenate([r.modes for r in kept]), names=TASKS)
    return episodes, labels, stats
