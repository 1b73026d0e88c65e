"""DVL: deep V-learning with one-step lookahead (Chen et al. 2017, 2019), as an SB3 algorithm."""

from __future__ import annotations

import contextlib
import time
import warnings
from typing import Any, ClassVar, Dict, Iterator, Optional, Type, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import LinearSchedule, obs_as_tensor, polyak_update
from torch.nn import functional as F

from crowd_sim.config import CrowdNavConfig
from sb3_crowd.dvl.policies import MultiInputPolicy, ValuePolicy, resolve_lookahead_precision
from sb3_crowd.hyperparams import check_ranges
from sb3_crowd.paper import GAMMA

SelfDVL = TypeVar("SelfDVL", bound="DVL")

#: Optimisers by name: the paper says Adam; the authors' code uses SGD with momentum 0.9.
OPTIMIZERS = {"adam": (th.optim.Adam, {}), "sgd": (th.optim.SGD, {"momentum": 0.9})}


def _check_finite(observation: Any) -> None:
    """A ``ValueError`` naming the entry of an observation (dict of arrays) that holds NaN or inf."""
    items = observation.items() if isinstance(observation, dict) else [("observation", observation)]
    for key, value in items:
        array = np.asarray(value)
        if array.dtype.kind in "fc" and not np.isfinite(array).all():
            raise ValueError(f"observation entry {key!r} contains NaN or inf: DVL cannot act on it")


class DVL(OffPolicyAlgorithm):
    """Deep V-learning: learn V(s), act by a = argmax_a R(s, a) + γ^{dt·v_pref} V(s'_a).

    The value policy (:class:`~sb3_crowd.dvl.policies.ValuePolicy`) evaluates all discrete
    actions in one batched pass, with the humans' next states from the observation. Training
    minimises (V(s) - y)² with the TD target y = r + γ^{dt·v_pref} V_target(s') (y = r at
    collision or success; timeouts bootstrap). Before RL, :meth:`pretrain` runs ORCA imitation:
    ``il_episodes`` ORCA-robot demonstrations, V regressed on their discounted returns, and the
    demonstrations seed the replay buffer.

    The RL defaults are the paper's recipe (docs/settings.md "Deep V-learning": γ 0.9, lr 0.001,
    batch 100, buffer 100k, ε 0.5 → 0.1); imitation defaults to 1,000 episodes, 20 epochs, lr 0.001
    and the optimiser to Adam;
    ``sb3-crowd train`` uses the fast recipe of ``zoo_configs/dvl.yml`` (the paper's is
    ``zoo_configs/dvl_paper.yml``).

    :param policy: ``"SARLPolicy"``, ``"LMSARLPolicy"``, ``"MultiInputPolicy"`` (any crowd
        extractor via ``policy_kwargs``) or a ValuePolicy class.
    :param env: a crowd env (id, env or VecEnv; discrete actions).
    :param learning_rate: RL learning rate (0.001).
    :param buffer_size: replay capacity (100,000 transitions).
    :param learning_starts: env steps before the first update.
    :param batch_size: minibatch size.
    :param tau: target update coefficient (1: hard copy).
    :param gamma: discount γ (0.9 per second at v_pref 1).
    :param train_freq: update every ``train_freq`` env steps (calls of ``env.step``).
    :param gradient_steps: gradient steps per update.
    :param target_update_interval: copy the value network to the target every this many env steps.
    :param exploration_fraction: fraction of training over which ε falls linearly.
    :param exploration_initial_eps: ε at the start (0.5).
    :param exploration_final_eps: ε after the fall (0.1).
    :param optimizer: ``"adam"`` or ``"sgd"`` (momentum 0.9, the authors' code); used for
        both imitation and RL unless ``policy_kwargs`` sets ``optimizer_class``.
    :param max_grad_norm: gradient clipping.
    :param averaging_tau: with a value, the model also keeps a Polyak average of the value
        network, V̄ ← (1 - τ) V̄ + τ V after every gradient step, and validation evaluates and
        saves that average (:meth:`averaged_value_net`); training still acts with V. ``None``
        (default): no average.
    :param il_episodes: ORCA demonstrations before RL (0: none).
    :param il_epochs: epochs of value regression on them.
    :param il_learning_rate: learning rate of that regression.
    :param il_batch_size: minibatch size of that regression.
    :param il_safety_space: ORCA robot safety space for demonstrations (``None``: docs/settings.md's
        0.15 m invisible, 0 visible).
    :param lookahead_precision: the precision of the value network's hidden layers in the
        lookahead while :meth:`learn` runs: the ε-greedy decisions of the rollouts and the
        validations inside it. ``"float32"`` (default), ``"bfloat16"`` (SARL and LM-SARL only;
        about twice as fast where the CPU has bf16 instructions; its decisions differ from
        float32's only between actions of nearly equal value) or ``"auto"`` (bfloat16 where it
        applies and the device has bf16 instructions, float32 elsewhere:
        :attr:`planned_precision` says which). The TD updates, imitation, every evaluation
        outside :meth:`learn`, export and a loaded model plan in float32
        (:meth:`~sb3_crowd.dvl.policies.ValueNetwork.lookahead_precision`).
    """

    #: The policy names DVL accepts: ``MultiInputPolicy`` (any crowd extractor) plus the policy of
    #: every method of :mod:`sb3_crowd.methods`, which adds them when it registers a method.
    policy_aliases: ClassVar[Dict[str, Type[BasePolicy]]] = {"MultiInputPolicy": MultiInputPolicy}
    policy: ValuePolicy
    exploration_schedule: Schedule
    #: Files saved before the setting existed load with float32.
    lookahead_precision: str = "float32"

    def __init__(
        self,
        policy: str | Type[ValuePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 100_000,
        learning_starts: int = 0,
        batch_size: int = 100,
        tau: float = 1.0,
        gamma: float = GAMMA,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        target_update_interval: int = 2000,
        exploration_fraction: float = 0.4,
        exploration_initial_eps: float = 0.5,
        exploration_final_eps: float = 0.1,
        optimizer: str = "adam",
        max_grad_norm: float = 10.0,
        averaging_tau: Optional[float] = None,
        il_episodes: int = 1000,
        il_epochs: int = 20,
        il_learning_rate: float = 1e-3,
        il_batch_size: int = 100,
        il_safety_space: Optional[float] = None,
        lookahead_precision: str = "float32",
        replay_buffer_class: Optional[Type[ReplayBuffer]] = None,
        replay_buffer_kwargs: Optional[Dict[str, Any]] = None,
        stats_window_size: int = 100,
        tensorboard_log: Optional[str] = None,
        policy_kwargs: Optional[Dict[str, Any]] = None,
        verbose: int = 0,
        seed: Optional[int] = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {sorted(OPTIMIZERS)}, got {optimizer!r}")
        check_ranges(
            dict(
                learning_rate=learning_rate,
                buffer_size=buffer_size,
                learning_starts=learning_starts,
                batch_size=batch_size,
                tau=tau,
                gamma=gamma,
                train_freq=train_freq,
                gradient_steps=gradient_steps,
                target_update_interval=target_update_interval,
                exploration_fraction=exploration_fraction,
                exploration_initial_eps=exploration_initial_eps,
                exploration_final_eps=exploration_final_eps,
                max_grad_norm=max_grad_norm,
                averaging_tau=averaging_tau,
                il_episodes=il_episodes,
                il_epochs=il_epochs,
                il_learning_rate=il_learning_rate,
                il_batch_size=il_batch_size,
                il_safety_space=il_safety_space,
                stats_window_size=stats_window_size,
                seed=seed,
            ),
            "DVL",
        )
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=(spaces.Discrete,),
            support_multi_env=True,
        )
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        self.target_update_interval = int(target_update_interval)
        self.optimizer_name = optimizer
        self.max_grad_norm = max_grad_norm
        self.averaging_tau = None if averaging_tau is None else float(averaging_tau)
        self.il_episodes = int(il_episodes)
        self.il_epochs = int(il_epochs)
        self.il_learning_rate = float(il_learning_rate)
        self.il_batch_size = int(il_batch_size)
        self.il_safety_space = il_safety_space
        self.lookahead_precision = lookahead_precision
        self.pretrained = False
        self.exploration_rate = 0.0
        self._n_calls = 0
        self.wall_clock = {"pretrain": 0.0, "learn": 0.0}
        if _init_setup_model:
            self._setup_model()

    @property
    def optimizer(self) -> str:
        """Deprecated: the optimiser's name is :attr:`optimizer_name`; the torch optimiser is
        ``model.policy.optimizer``."""
        warnings.warn(
            "DVL.optimizer is deprecated (it is the optimiser's name, not torch's optimiser): "
            "use DVL.optimizer_name, or model.policy.optimizer for the torch optimiser",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.optimizer_name

    # -- setup --------------------------------------------------------------------------------
    def _setup_model(self) -> None:
        if "crowd_config" not in self.policy_kwargs:
            self.policy_kwargs["crowd_config"] = self._env_config().to_dict()
        self.policy_kwargs.setdefault("gamma", self.gamma)
        if "optimizer_class" not in self.policy_kwargs:
            # files saved before the attribute was renamed hold "optimizer" instead
            name = self.__dict__.get("optimizer_name", self.__dict__.get("optimizer", "adam"))
            self.optimizer_name = name
            cls, kwargs = OPTIMIZERS[name]
            self.policy_kwargs["optimizer_class"] = cls
            self.policy_kwargs["optimizer_kwargs"] = {**kwargs, **self.policy_kwargs.get("optimizer_kwargs", {})}
        super()._setup_model()
        resolve_lookahead_precision(self.lookahead_precision, self.policy.value_net)  # a bad setting fails here
        if self.averaging_tau is not None:  # part of the policy's state dict: saved and loaded with it
            with th.random.fork_rng(devices=[]):  # its throwaway init leaves the seeded RNG stream as it was
                self.policy.value_net_average = self.policy.make_value_net().to(self.device)
            self.policy.value_net_average.load_state_dict(self.policy.value_net.state_dict())
            self.policy.value_net_average.set_training_mode(False)
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )

    def _env_config(self) -> CrowdNavConfig:
        if self.env is None:
            return CrowdNavConfig()
        try:
            config = self.env.get_attr("config")[0]
        except AttributeError as exc:
            raise ValueError(
                "DVL needs a crowd_sim env (its `config` attribute gives the action set, time step "
                "and reward of the lookahead), or policy_kwargs=dict(crowd_config=...)"
            ) from exc
        if config.action_type != "discrete":
            raise ValueError(f"DVL needs action_type='discrete', the env has {config.action_type!r}")
        return config

    @property
    def crowd_config(self) -> CrowdNavConfig:
        """The world settings the policy's lookahead uses (saved with the model)."""
        return self.policy.crowd_config

    # -- acting -------------------------------------------------------------------------------
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        """Greedy lookahead action; with ``deterministic=False``, ε-greedy per observation.

        A ``ValueError`` for an observation with NaN or inf: the lookahead's values would all be
        NaN, and their argmax (action 0, stop) would look like a decision.
        """
        _check_finite(observation)
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        if not deterministic and self.exploration_rate > 0:
            action = np.array(action, copy=True)
            flat = action.reshape(-1)
            explore = np.random.rand(flat.size) < self.exploration_rate
            if explore.any():
                flat[explore] = np.random.randint(self.action_space.n, size=int(explore.sum()))
            action = flat.reshape(action.shape)
        return action, state

    def _on_step(self) -> None:
        self._n_calls += 1
        if self._n_calls % max(self.target_update_interval // self.n_envs, 1) == 0:
            polyak_update(self.policy.value_net.parameters(), self.policy.value_net_target.parameters(), self.tau)
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    # -- learning -----------------------------------------------------------------------------
    def td_targets(self, rewards: th.Tensor, next_observations, dones: th.Tensor, observations) -> th.Tensor:
        """y = r + (1 - done) γ^{dt·v_pref} V_target(s') ``[batch]`` (done: collision/success)."""
        with th.no_grad():
            v_next = self.policy.value(next_observations, target=True)
            discount = th.pow(
                th.as_tensor(self.gamma, dtype=v_next.dtype), self.crowd_config.time_step * observations["robot"][:, 7]
            )
            return rewards.reshape(-1) + (1.0 - dones.reshape(-1)) * discount * v_next

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        losses = []
        for _ in range(gradient_steps):
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            target = self.td_targets(data.rewards, data.next_observations, data.dones, data.observations)
            value = self.policy.value(data.observations)
            loss = F.mse_loss(value, target)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.value_net.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            if self.averaging_tau is not None:
                polyak_update(
                    self.policy.value_net.parameters(), self.policy.value_net_average.parameters(), self.averaging_tau
                )
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))

    def pretrain(
        self,
        episodes: Optional[int] = None,
        epochs: Optional[int] = None,
        learning_rate: Optional[float] = None,
        batch_size: Optional[int] = None,
        safety_space: Optional[float] = None,
        seed_buffer: bool = True,
        progress_bar: bool = False,
    ) -> Dict[str, Any]:
        """ORCA imitation: collect demonstrations, regress V on their returns, seed the buffer.

        Arguments default to the model's ``il_*`` settings. Returns a summary dict (episodes
        kept, transitions, outcomes, final loss, seconds). Marks the model as pretrained, so a
        later ``learn()`` does not pretrain again.
        """
        from sb3_crowd.imitation import collect_demonstrations

        start = time.perf_counter()
        episodes = self.il_episodes if episodes is None else int(episodes)
        epochs = self.il_epochs if epochs is None else int(epochs)
        lr = self.il_learning_rate if learning_rate is None else float(learning_rate)
        batch_size = self.il_batch_size if batch_size is None else int(batch_size)
        safety = self.il_safety_space if safety_space is None else safety_space
        demos = collect_demonstrations(self.crowd_config, episodes, safety_space=safety, gamma=self.gamma)
        obs = obs_as_tensor(demos.obs, self.device)
        returns = th.as_tensor(demos.returns, device=self.device)
        policy = self.policy
        policy.set_training_mode(True)
        optimizer = policy.optimizer_class(policy.value_net.parameters(), lr=lr, **policy.optimizer_kwargs)
        n = len(demos)
        iterator = range(epochs)
        if progress_bar:
            from tqdm.auto import tqdm

            iterator = tqdm(iterator, desc="imitation", unit="epoch", leave=False)
        loss_value = float("nan")
        for _ in iterator:
            perm = th.randperm(n, device=self.device)
            total = 0.0
            for i in range(0, n, batch_size):
                idx = perm[i : i + batch_size]
                value = policy.value({k: v[idx] for k, v in obs.items()})
                loss = F.mse_loss(value, returns[idx])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += loss.item() * len(idx)
            loss_value = total / n
        policy.value_net_target.load_state_dict(policy.value_net.state_dict())
        if self.averaging_tau is not None:  # the average starts from the imitation model
            policy.value_net_average.load_state_dict(policy.value_net.state_dict())
        policy.set_training_mode(False)
        if seed_buffer and self.replay_buffer is not None:
            self._seed_replay_buffer(demos)
        self.pretrained = True
        seconds = time.perf_counter() - start
        self.wall_clock["pretrain"] += seconds
        summary = {
            "episodes": demos.episodes,
            "transitions": n,
            "events": demos.events,
            "loss": loss_value,
            "returns_var": float(np.var(demos.returns)),
            "seconds": seconds,
        }
        if getattr(self, "_logger", None) is not None:  # set by learn() or set_logger()
            self.logger.record("imitation/loss", loss_value)
            self.logger.record("imitation/episodes", demos.episodes)
            self.logger.record("imitation/seconds", seconds)
        if self.verbose:
            print(
                f"imitation: {demos.episodes} episodes {demos.events}, {n} transitions, "
                f"{epochs} epochs, loss {loss_value:.4f}, {seconds:.1f} s"
            )
        return summary

    def _seed_replay_buffer(self, demos) -> None:
        """Add the demonstrations to the replay buffer, ``n_envs`` transitions per row."""
        e = self.n_envs
        for i in range(0, len(demos) - e + 1, e):
            sl = slice(i, i + e)
            self.replay_buffer.add(
                {k: v[sl] for k, v in demos.obs.items()},
                {k: v[sl] for k, v in demos.next_obs.items()},
                demos.actions[sl].reshape(e, 1),
                demos.rewards[sl],
                demos.dones[sl].astype(np.float32),
                [{} for _ in range(e)],
            )

    def _setup_learn(
        self, total_timesteps, callback=None, reset_num_timesteps=True, tb_log_name="run", progress_bar=False
    ):
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if self.il_episodes > 0 and not self.pretrained:
            self.pretrain(progress_bar=progress_bar)
            self.logger.dump(step=self.num_timesteps)
        return result

    def learn(
        self: SelfDVL,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "DVL",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfDVL:
        """Imitation pretraining (once, if ``il_episodes > 0``), then deep V-learning."""
        start = time.perf_counter()
        try:
            with self.policy.value_net.lookahead_precision(self.planned_precision):
                return super().learn(
                    total_timesteps=total_timesteps,
                    callback=callback,
                    log_interval=log_interval,
                    tb_log_name=tb_log_name,
                    reset_num_timesteps=reset_num_timesteps,
                    progress_bar=progress_bar,
                )
        finally:
            self.wall_clock["learn"] += time.perf_counter() - start

    @property
    def planned_precision(self) -> str:
        """The precision :meth:`learn` plans in on this machine (``lookahead_precision``, with
        ``"auto"`` resolved)."""
        return resolve_lookahead_precision(self.lookahead_precision, self.policy.value_net)

    @contextlib.contextmanager
    def averaged_value_net(self) -> Iterator["DVL"]:
        """Within the block, the policy's value network holds the Polyak average V̄.

        Acting, evaluating and saving inside it use V̄ (a model saved there loads as the average,
        with no special code); on exit the online weights are restored exactly. Without
        ``averaging_tau`` it changes nothing.
        """
        average = getattr(self.policy, "value_net_average", None)
        if average is None:
            yield self
            return
        online = {k: v.detach().clone() for k, v in self.policy.value_net.state_dict().items()}
        self.policy.value_net.load_state_dict(average.state_dict())
        try:
            yield self
        finally:
            self.policy.value_net.load_state_dict(online)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "policy.optimizer"], []
