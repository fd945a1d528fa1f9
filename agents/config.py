"""Hyperparameters per environment and algorithm (rl-baselines3-zoo style: one readable entry per
pair). Every agent trains with the plant randomized at each reset (resonance frequency, damping
and loop gain each within ±10 %, ``plant_variation=0.1``). Trained on the nominal plant only,
agents learn F_LTI1-like wide notches that go unstable on the benchmark's +10 % resonance case;
within ±10 % they meet that corner too rarely to respect it fully (see the README); ±15 % is too
harsh a range for this drive: at +15 % resonances the main loop alone keeps 0.7 dB of gain margin.

Budgets are sized for a 2-core CPU with torch.set_num_threads(1): SB3 2.9 runs PPO at ~1,700
steps/s there, SAC at ~50-60 and TD3 at ~110 gradient steps/s, so SAC/TD3 take one gradient step
per vector step of several envs."""

from __future__ import annotations

TRAIN_ENV = dict(plant_variation=0.1)

HYPERPARAMS: dict[tuple[str, str], dict] = {
    # Episodes differ a lot (track, NRRO level, plant) while a gain change moves the return by a
    # few per cent: large batches, a small step and a small initial action noise keep PPO's
    # deterministic policy improving (n_steps=128, lr=3e-4, log_std=-1 drifted away from it).
    ("HDDTrackFollow-v0", "ppo"): dict(
        n_envs=16, normalize=True, timesteps=600_000, env_kwargs=TRAIN_ENV,
        kwargs=dict(n_steps=512, batch_size=1024, n_epochs=5, gamma=0.98, gae_lambda=0.9,
                    learning_rate=1e-4, clip_range=0.1, ent_coef=0.0,
                    policy_kwargs=dict(net_arch=[64, 64], log_std_init=-1.6)),
    ),
    # SAC's automatic entropy starting at 1.0 wandered off the good initial gains; a small fixed
    # start and a slower learning rate keep it near them.
    ("HDDTrackFollow-v0", "sac"): dict(
        n_envs=4, normalize=True, timesteps=40_000, env_kwargs=TRAIN_ENV,
        kwargs=dict(buffer_size=100_000, learning_starts=2_000, batch_size=256, tau=0.01, gamma=0.98,
                    learning_rate=1e-4, train_freq=1, gradient_steps=1, ent_coef="auto_0.01",
                    policy_kwargs=dict(net_arch=[64, 64], log_std_init=-2.0)),
    ),
    ("HDDTrackFollow-v0", "td3"): dict(
        n_envs=4, normalize=True, timesteps=30_000, action_noise=0.1, env_kwargs=TRAIN_ENV,
        kwargs=dict(buffer_size=100_000, learning_starts=2_000, batch_size=256, tau=0.01, gamma=0.98,
                    learning_rate=5e-4, train_freq=1, gradient_steps=1,
                    policy_kwargs=dict(net_arch=[64, 64])),
    ),
    ("HDDTrackSeek-v0", "ppo"): dict(
        n_envs=16, normalize=True, timesteps=600_000, env_kwargs=TRAIN_ENV,
        kwargs=dict(n_steps=512, batch_size=1024, n_epochs=5, gamma=0.98, gae_lambda=0.9,
                    learning_rate=1e-4, clip_range=0.1, ent_coef=0.0,
                    policy_kwargs=dict(net_arch=[64, 64], log_std_init=-1.6)),
    ),
}
# sb3-contrib's RecurrentPPO (an LSTM policy): for scenario sets whose hidden condition (plant,
# RRO line position, head) must be inferred from the PES seen so far. Rollouts of 80 steps per env
# (two 40-decision track-follow episodes) for the LSTM's truncated back-propagation.
for _env in ("HDDTrackFollow-v0", "HDDTrackSeek-v0"):
    HYPERPARAMS[(_env, "recurrentppo")] = dict(
        n_envs=16, normalize=True, timesteps=400_000, env_kwargs=TRAIN_ENV,
        kwargs=dict(n_steps=80, batch_size=640, n_epochs=5, gamma=0.98, gae_lambda=0.9, learning_rate=3e-4,
                    clip_range=0.1, ent_coef=0.0,
                    policy_kwargs=dict(net_arch=[64], lstm_hidden_size=64, log_std_init=-1.6)))
HYPERPARAMS[("HDDTrackSeek-v0", "sac")] = HYPERPARAMS[("HDDTrackFollow-v0", "sac")]
HYPERPARAMS[("HDDTrackSeek-v0", "td3")] = HYPERPARAMS[("HDDTrackFollow-v0", "td3")]

ALGOS = ("ppo", "sac", "td3", "recurrentppo")


def algo_class(algo: str):
    """The SB3 (or sb3-contrib) class of ``algo``."""
    if algo == "recurrentppo":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    from stable_baselines3 import PPO, SAC, TD3

    return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]


def hyperparams(env_id: str, algo: str) -> dict:
    """The entry for (env_id, algo); ValueError naming the allowed pairs otherwise."""
    try:
        return HYPERPARAMS[(env_id, algo)]
    except KeyError:
        raise ValueError(f"no hyperparameters for ({env_id!r}, {algo!r}); known: "
                         f"{sorted(HYPERPARAMS)}") from None
