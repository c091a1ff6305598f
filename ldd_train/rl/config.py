"""The typed config of ``ldd-train rl``: its fields are the command's options (``click_options``)
and the resolved values are saved in ``RUN_DIR/config.json``. Fields left at ``None`` are filled by
the method preset and the environment's defaults (``methods.py``) before the run starts."""
from __future__ import annotations

from dataclasses import dataclass

from ..config import _help


@dataclass
class RLConfig:
    env: str = _help("environment id (ldd_envs registry), e.g. messenger-stage1, rtfm-s1-v0, two-exits-v0",
                     default="")
    method: str = _help("rl (tabula rasa) | ldd (teacher init + distillation) | ldd-no-init (the paper's "
                        "LDD-init: distillation only) | ldd-no-distill (the paper's LDD-distill: init only) "
                        "| reward (reward shaping with the teacher's predictions)", default="rl")
    teacher: str = _help("pretraining run directory or its teacher.pt (needed by every method but rl)",
                         default="")
    algo: str = _help("impala (V-trace actor-critic) | ppo (clipped objective, GAE)", default="impala")
    out: str = _help("run directory (default runs/rl-<env>-<method>-s<seed>)", default="")
    frames: int = _help("environment steps to train for, over all environments", default=100_000)
    actors: int = _help("IMPALA actor processes (0 = act and learn in turn in this process: deterministic, "
                        "exactly resumable); PPO always acts in this process", default=2)
    envs_per_actor: int = _help("environments stepped together by each actor (PPO: the number of "
                                "environments)", default=8)
    unroll: int = _help("steps per unroll (IMPALA) or per rollout (PPO)", default=20)
    batch_size: int = _help("IMPALA: unrolls per learner step, a multiple of --envs-per-actor", default=0)
    seed: int = _help("seed of the model, the action sampling and the environments", default=0)
    init: str = _help("agent initialisation: teacher | none (default: from --method) | PATH of an agent file "
                      "(ldd-train bc: the whole agent) or teacher file (its encoder)", default="")
    alpha_d: float = _help("distillation weight alpha_d (default: from --method and the environment: 1.0 for "
                           "the SILG games, 0.01 for Messenger)", default=None)
    distill_steps: str = _help("distil every step of each unroll (all) or only its first (first, as upstream "
                               "RTFM did)", default="all")
    distill_loss: str = _help("mse (mean squared error, upstream) | l2 (mean L2 distance, the paper's text)",
                              default="mse")
    shaping_beta: float = _help("reward method: reward - beta * fraction of cells the teacher mispredicts",
                                default=0.01)
    gamma: float = _help("discount", default=0.99)
    entropy_cost: float = _help("entropy bonus weight (default: the environment's, appendix D)", default=None)
    baseline_cost: float = _help("value loss weight (default: the environment's, appendix D)", default=None)
    optimizer: str = _help("rmsprop | adam (default: the environment's, appendix D)", default="")
    lr: float = _help("learning rate (default: the environment's, appendix D)", default=None)
    optim_eps: float = _help("optimiser epsilon (default: the environment's)", default=None)
    rmsprop_alpha: float = _help("RMSProp smoothing constant", default=0.99)
    adam_beta1: float = _help("Adam beta1 (default: the environment's)", default=None)
    lr_decay: bool = _help("decay the learning rate linearly to 0 over --frames (upstream RTFM)",
                           default=False)
    grad_clip: float = _help("gradient norm clip (0 = off)", default=40.0)
    reward_clip: float = _help("clip environment rewards to [-c, c] (0 = off)", default=1.0)
    gae_lambda: float = _help("PPO: GAE lambda", default=0.95)
    ppo_clip: float = _help("PPO: ratio clip", default=0.2)
    ppo_epochs: int = _help("PPO: epochs per rollout", default=4)
    ppo_minibatches: int = _help("PPO: minibatches per epoch (split over environments)", default=4)
    model: str = _help("encoder from the registry (ldd_train/models: grid_text, emma, nethack, text, ...) "
                       "when there is no teacher (default: the one for the environment's fields; with a "
                       "teacher the agent has the teacher's)", default="")
    model_size: str = _help("the encoder's named size where it has them (grid_text: small | paper, the "
                            "paper's SIR sizes); the same as --model-args size=NAME", default="")
    model_args: dict = _help("encoder settings, KEY=VALUE, when there is no teacher (with a teacher the "
                             "agent uses the teacher's encoder settings)", default_factory=dict)
    text_len: int = _help("tokens kept per step text field (default: the teacher's)", default=0)
    episode_text_len: int = _help("tokens kept per episode text field such as the manual (default: the "
                                  "teacher's)", default=0)
    vocab_episodes: int = _help("episodes of the training split played (by the game's expert, else at "
                                "random) to build the text vocabularies when there is no teacher; ALFWorld "
                                "resets cost ~0.7 s each, so a few do for a handful of games", default=200,
                                low=1)
    command_scorer: str = _help("where the environment lists its actions as text (ALFWorld's admissible "
                                "commands): on = the policy's logits are the text encoder's scores of each "
                                "command's words (refused where the encoder scores no command list), off = "
                                "a head over the action slots; auto = on wherever the encoder can score the "
                                "list, with or without --teacher or an --init teacher file (their encoder "
                                "reads it as one text, the scored rows come beside it), else off. An --init "
                                "agent file keeps its trained head: auto follows it (off for ldd-train bc's "
                                "slot head, so no rows are made), on is refused for a slot head and off for "
                                "a scorer", default="auto", choices=("auto", "on", "off"))
    command_len: int = _help("tokens kept per command when commands are scored", default=12, low=1)
    env_args: dict = _help("environment arguments, KEY=VALUE (JSON values), e.g. max_steps=8",
                           default_factory=dict)
    train_split: str = _help("environment split to train on", default="train")
    eval_split: str = _help("held-out split to evaluate on", default="test")
    eval_episodes: int = _help("held-out episodes per evaluation (fixed seeds), played greedily and sampled",
                               default=200)
    eval_every: int = _help("frames between held-out evaluations (0 = only at the end)", default=0)
    eval_envs: int = _help("environments played at once during evaluation", default=32)
    checkpoint_every: int = _help("learner updates between checkpoints (0 = only at the end); the "
                                  "environments start new episodes at each checkpoint", default=100)
    keep_checkpoints: int = _help("checkpoints kept besides the last (0 = all)", default=2)
    log_every: int = _help("learner updates between metric rows", default=10)
    export: bool = _help("write RUN_DIR/policy.pt2 at the end (torch.export; takes a while)", default=True)
    device: str = _help("learner device: cpu | cuda | cuda:N (actors always run on the CPU)", default="cpu")
    threads: int = _help("torch threads of the learner (0 = torch's default); actors use 1", default=0)
    progress: bool = _help("show a progress bar", default=True)
