"""`make bench`'s Gymnasium section: what a plant stepped in Python costs, and what tracing V every k-th iterate saves.

Two measurements, each side by side in one run: seconds per 1000 plant steps (one state of one flight one step on)
for each environment, as the kind steps a batch of flights (one loop per time step: inside it MuJoCo's batched
``mujoco.rollout`` where it reproduces the environment's step, else the environment row by row) beside
gymnasium's own vector API (``SyncVectorEnv``: one environment per flight, each one's state set before its step);
and the refine stage of one seed with V (eq. (3)) traced at every iterate against every k-th
(``refine.deployment_trace_every``), with the θ each method ends at compared bit for bit.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["bench_gym_plant_steps", "bench_trace_cadence", "gym_section", "GYM_ENVIRONMENTS"]

#: the environments of the plant-step benchmark (the committed Gymnasium experiments' plants)
GYM_ENVIRONMENTS = ("Pendulum-v1", "InvertedPendulum-v5")


def _environment(env_id: str, config_path: Path):
    """The kind's environment of ``config_path``'s system with ``env`` replaced by ``env_id``."""
    from spc_cli.api import load_config
    from spc_cli.systems.gymnasium_env import environment

    return environment(load_config(config_path, [f"system.env={env_id}"]).system)


def _stabilizing_gain(env) -> np.ndarray:
    """The LQR gain K (m, n) of the environment's linearization (Q = I, R = I): u = −K x holds it upright."""
    from spc_cli.lq import lqr_gain

    A, B = env.linearization.A, env.linearization.B
    return lqr_gain(A, B, np.eye(A.shape[0]), np.eye(B.shape[1]))


def bench_gym_plant_steps(config_path: Path, flights: int, steps: int, repeats: int) -> list[dict]:
    """Seconds per 1000 plant steps of ``flights`` flights stepped ``steps`` times under the linearization's LQR plus
    a small random input, by the kind and by ``SyncVectorEnv``, for each of :data:`GYM_ENVIRONMENTS`; the ratio is
    the vector API's time over the kind's. (Held upright, no MuJoCo joint reaches its limit, where the constraint
    solver's warm start, each flight's own previous step's in the vector API and zero in the kind's batch, moves a
    step at the solver's tolerance.)"""
    import gymnasium

    from spc_cli.systems.gymnasium_env import read_state, write_state

    from .benchmarks import _median_time  # here: benchmarks imports this module

    class NeverEnds(gymnasium.Wrapper):
        """An environment whose episodes never end (the pipeline sets its state at every step, as the kind does)."""

        def step(self, action):
            observation, reward, _terminated, _truncated, info = self.env.step(action)
            return observation, reward, False, False, info

    rows = []
    for env_id in GYM_ENVIRONMENTS:
        env = _environment(env_id, config_path)
        rng = np.random.default_rng(0)
        x0 = env.sample_initial_states(rng, flights) * 0.1
        U = 0.01 * rng.standard_normal((steps, flights, env.input_dim))
        noise = np.zeros((flights, env.state_dim))
        K = _stabilizing_gain(env)  # flights held near the equilibrium, as the pipeline's are (no joint at a limit)

        def kind(env=env, x0=x0, U=U, noise=noise, K=K):
            x = x0
            for t in range(steps):
                x = env.step(x, U[t] - x @ K.T, t, noise)
            return x

        vector = gymnasium.vector.SyncVectorEnv(
            [lambda env_id=env_id: NeverEnds(gymnasium.make(env_id))] * flights,
            autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED,  # the pipeline sets every state: never reset
        )
        vector.reset(seed=0)

        def sync(env=env, vector=vector, x0=x0, U=U, K=K):
            x = x0 + env.x_star
            for t in range(steps):
                for sub, row in zip(vector.envs, x, strict=True):
                    write_state(sub.unwrapped, env.settable, row)
                vector.step(U[t] - (x - env.x_star) @ K.T + env.u_star)
                x = np.stack([read_state(sub.unwrapped, env.settable) for sub in vector.envs])
            return x - env.x_star

        kind_s, sync_s = (_median_time(fn, repeats) * 1000.0 / (flights * steps) for fn in (kind, sync))
        np.testing.assert_allclose(sync(), kind(), rtol=0, atol=1e-9)  # the same flights, both ways
        rows.append(
            {
                "benchmark": "gym_plant_steps",
                "variant": env_id,
                "size": flights * steps,
                "fast_s": kind_s,
                "reference_s": sync_s,
                "ratio": sync_s / kind_s,
                "path": "mujoco.rollout, every row at once" if env.batch is not None else "env.step, row by row",
            }  # fmt: skip
        )
        vector.close()
    return rows


def bench_trace_cadence(config_path: Path, every: int, overrides=(), log=print) -> list[dict]:
    """The refine stage of seed 0 of ``config_path`` with ``overrides`` (upstream stages run into a temporary folder)
    with V traced at every iterate and at every ``every``-th: wall time of each, and whether every method's θ is the
    same."""
    from spc_cli.api import run_stage

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp) / "run"
        for stage in ("collect", "identify", "build-scenarios"):
            run_stage(stage, config_path, 0, workdir=work, overrides=list(overrides))
        thetas, times = {}, {}
        for k in (1, every):
            log(f"bench: refine of {config_path.name} with V traced every {k} iterate(s)")
            start = time.perf_counter()
            run_stage("refine", config_path, 0, workdir=work, overrides=[*overrides, f"refine.deployment_trace_every={k}"],
                      force=True)  # fmt: skip
            times[k] = time.perf_counter() - start
            thetas[k] = {p.parent.name: np.load(p)["theta"] for p in sorted((work / "refine").glob("*/model.npz"))}
    same = all(np.array_equal(thetas[1][m], thetas[every][m]) for m in thetas[1])
    rows.append(
        {
            "benchmark": "trace_cadence",
            "variant": config_path.stem,
            "size": every,
            "fast_s": times[every],
            "reference_s": times[1],
            "ratio": times[1] / times[every],
            "same_theta": same,
            "methods": len(thetas[1]),
            "overrides": " ".join(overrides),
        }  # fmt: skip
    )
    return rows


def gym_section(frame: pd.DataFrame) -> list[str]:
    """The markdown of the Gymnasium section (empty when neither benchmark ran)."""
    steps = frame[frame.benchmark == "gym_plant_steps"] if "benchmark" in frame else frame.iloc[:0]
    cadence = frame[frame.benchmark == "trace_cadence"] if "benchmark" in frame else frame.iloc[:0]
    if steps.empty and cadence.empty:
        return []
    md = ["## Gymnasium plants: plant steps, and V traced every k-th iterate", ""]
    if not steps.empty:
        md += [
            f"Seconds per 1000 plant steps ({int(steps['size'].iloc[0])} steps: flights × time steps), the kind's "
            "batch (one loop per time step, from the states the pipeline sets; inside it the path named) beside "
            "gymnasium's `SyncVectorEnv` (one environment per flight, its state set before each step); both end at "
            "the same states.",
            "",
            "| environment | the kind's path | the kind (s / 1000 steps) | SyncVectorEnv (s / 1000 steps) | "
            "SyncVectorEnv / the kind |",
            "|---|---|---|---|---|",
            *[
                f"| {r.variant} | {r.path} | {r.fast_s:.4g} | {r.reference_s:.4g} | {r.ratio:.2f}× |"
                for r in steps.itertuples()
            ],
            "",
        ]
    for r in cadence.itertuples():
        md += [
            f"The refine stage of {r.variant} (`{r.overrides}`), seed 0 ({r.methods:.0f} methods): V traced at every "
            "iterate "
            f"{r.reference_s:.1f} s, at every {int(r.size)}th and the last {r.fast_s:.1f} s ({r.ratio:.2f}× faster); "
            + ("every method ends at the same θ, bit for bit." if r.same_theta else "**some method's θ differs.**"),
            "",
        ]
    return md
