"""Live environment observations -> the agent's (and teacher's) input tensors, exactly as
``ldd_train.data.stream.WindowStream`` makes them from a dataset of the same game.

An ``ldd_envs`` observation is a dict: symbol grids (uint8 arrays), step text (``inventory``...),
episode text (``manual``, ``task``) and ``action_mask``. :class:`ObservationConverter` turns a list of
them (one per environment) into ``[E, ...]`` tensors:

* dense fields (grids, scalars): stacked, cast to the field's stored dtype (what the dataset holds;
  uint16 / uint32 become int64, as the stream does);
* step text: ``[E, text_len]`` int64 ids, episode text ``[E, episode_text_len]``: tokenised by
  ``Vocab.encode`` (lower-cased ``\\w+`` words, truncated, right-padded with 0; unknown words 1), the
  same ids ``Vocab.encode_table`` gives the stream;
* ``action_mask``: bool ``[E, A]``, when the environment gives one;
* a command list (a text field whose ``FieldInfo.shape`` is ``(K, Lc)``: ALFWorld's ``admissible``, a JSON
  array holding the command of each action slot): ``[E, K, Lc]``, row ``k`` the ids of slot ``k``'s command
  (``Vocab.encode`` of that command alone), all-zero rows for empty slots. :func:`for_agent` lays the
  list out so when the agent scores commands (``RLConfig.command_scorer``), with ``K`` the number of
  actions; otherwise the list is one text ``[E, text_len]`` as a dataset stores it.

So a teacher pretrained on recorded demonstrations sees in RL the ids it saw in pretraining
(``tests/train/test_agent.py`` checks a dataset step against the live observation of the same state).

Vocabularies: with a teacher, its own (``extra["vocabs"]`` of the teacher file), its fields and
lengths; without one, built from the environment's training split by :func:`env_vocabs`: the text of
``vocab_episodes`` episodes played by the game's expert (the random policy when it has none), counted
as ``build_vocab`` counts a dataset (step text per step, episode text per episode), most frequent
first. Held-out text made of the same words then gets the same ids; words never seen in training
are unknown (id 1), as they are to a teacher. ``ObservationConverter.spec()`` records fields and
vocabularies, so a run directory can rebuild the converter (resume, evaluation, export).
"""
from __future__ import annotations

import json
import logging
from collections import Counter
from typing import Any

import numpy as np
import torch
from ldd_data.format.schema import EPISODE_LANGUAGE

from ..config import InputError
from ..data.vocab import Vocab, tokenize
from ..models import ENCODERS, FieldInfo, default_encoder
from ..models.agent import Agent
from ..models.grid_text import add_word_tokens

log = logging.getLogger(__name__)

TEXT_KINDS = ("text", "episode_text")
SPEC_VERSION = 1


def _tensor(a: np.ndarray) -> torch.Tensor:
    if a.dtype in (np.uint16, np.uint32):   # as the stream: torch has no unsigned 16/32-bit math
        a = a.astype(np.int64)
    return torch.from_numpy(np.ascontiguousarray(a))


class ObservationConverter:
    """``converter(observations: list[dict]) -> {field: tensor [E, ...]}`` for the fields in
    ``fields`` (``FieldInfo`` by name) plus ``action_mask``.

    ``vocabs``: a :class:`Vocab` per text field. ``constants``: episode text the environment does not
    put in its observations (NetHack's fixed ``task``), used for every observation."""

    def __init__(self, fields: dict[str, FieldInfo], vocabs: dict[str, Vocab],
                 constants: dict[str, str] | None = None, sources: dict[str, str] | None = None):
        self.fields, self.vocabs = dict(fields), dict(vocabs)
        self.constants = dict(constants or {})
        # key -> the observation field it is read from, where they differ (a teacher's one-text command
        # list, and beside it the same list as rows for the agent's scorer: admissible_rows <- admissible)
        self.sources = dict(sources or {})
        # what the agent's encoder must be told about the layout (Agent settings); for_agent fills it
        self.encoder_settings: dict[str, Any] = {}
        self._rows: dict[tuple[str, str], np.ndarray] = {}
        missing = [n for n, f in self.fields.items() if f.kind in TEXT_KINDS and n not in self.vocabs]
        if missing:
            raise ValueError(f"no vocabulary for text fields {missing}")
        for n, f in self.fields.items():
            if f.kind in TEXT_KINDS and f.vocab_size and f.vocab_size != len(self.vocabs[n]):
                raise ValueError(f"text field {n!r}: the model expects {f.vocab_size} token ids, "
                                 f"its vocabulary has {len(self.vocabs[n])}")

    def __call__(self, observations: list[dict[str, Any]]) -> dict[str, torch.Tensor]:
        if not observations:
            raise ValueError("no observations to convert")
        out = {}
        for n, f in self.fields.items():
            if f.kind in TEXT_KINDS and len(f.shape) == 2:
                src = self.sources.get(n, n)
                out[n] = torch.from_numpy(np.stack([self._command_rows(n, self._value(o, src))
                                                    for o in observations]))
            elif f.kind in TEXT_KINDS:
                vocab, L = self.vocabs[n], int(f.shape[0])
                rows = [vocab.encode(self._value(o, n), L) for o in observations]
                out[n] = torch.from_numpy(np.stack(rows))
            else:
                out[n] = _tensor(np.stack([np.asarray(self._value(o, n), dtype=f.dtype)
                                           for o in observations]))
        if "action_mask" in observations[0]:
            out["action_mask"] = torch.from_numpy(np.stack([np.asarray(o["action_mask"], bool)
                                                            for o in observations]))
        return out

    def _value(self, obs: dict[str, Any], name: str):
        if name in obs:
            return obs[name]
        if name in self.constants:
            return self.constants[name]
        raise KeyError(f"observation has no field {name!r} (it has {sorted(obs)})")

    def _command_rows(self, name: str, value) -> np.ndarray:
        """``[K, Lc]`` ids of a command list (a JSON array string or a list), one command a row."""
        key = (name, value if isinstance(value, str) else json.dumps(value))
        rows = self._rows.get(key)
        if rows is not None:
            return rows
        K, Lc = (int(x) for x in self.fields[name].shape)
        try:
            commands = json.loads(value) if isinstance(value, str) else list(value or [])
        except ValueError as e:
            raise ValueError(f"field {name!r}: not a JSON list of commands ({e}): {str(value)[:80]!r}") \
                from None
        if not isinstance(commands, list):
            raise ValueError(f"field {name!r}: not a JSON list of commands: {str(value)[:80]!r}")
        rows = np.zeros((K, Lc), np.int64)
        for k, c in enumerate(commands[:K]):   # the environment offers the first K (its action slots)
            rows[k] = self.vocabs[name].encode(str(c), Lc)
        if len(self._rows) < 1 << 14:
            self._rows[key] = rows
        return rows

    def text_fields(self) -> dict[str, tuple[Vocab, int]]:
        """{text field: (vocabulary, token positions)}; a command list's are per command."""
        return {n: (self.vocabs[n], int(f.shape[-1])) for n, f in self.fields.items() if f.kind in TEXT_KINDS}

    def command_fields(self) -> dict[str, int]:
        """{command-list field: K, the commands (rows) it holds}."""
        return {n: int(f.shape[0]) for n, f in self.fields.items()
                if f.kind in TEXT_KINDS and len(f.shape) == 2}

    def spec(self) -> dict:
        return {"version": SPEC_VERSION, "fields": {n: f.to_dict() for n, f in self.fields.items()},
                "vocabs": {n: v.to_json() for n, v in self.vocabs.items()}, "constants": self.constants,
                "encoder_settings": self.encoder_settings, "sources": self.sources}

    @classmethod
    def from_spec(cls, spec: dict) -> ObservationConverter:
        if spec.get("version") != SPEC_VERSION:
            raise ValueError(f"observation converter spec version {spec.get('version')!r}; "
                             f"this code reads {SPEC_VERSION}")
        conv = cls({n: FieldInfo.from_dict(d) for n, d in spec["fields"].items()},
                   {n: Vocab.from_json(d) for n, d in spec["vocabs"].items()}, spec.get("constants"),
                   spec.get("sources"))
        conv.encoder_settings = dict(spec.get("encoder_settings") or {})
        return conv


# --------------------------------------------------------------------------- what an environment offers
def env_kinds(env, obs: dict[str, Any] | None = None) -> dict[str, str]:
    """name -> kind of the environment's per-step dataset fields (``env.fields``) and of its episode
    text (``episode_values()`` of the current episode, and episode-text keys of ``obs``), the way
    ``pretrain.available_fields`` lists a dataset's. ``env`` must have been reset."""
    kinds = {f.name: f.kind for f in env.fields if f.name != "action"}
    episode = env.episode_values() or {}
    for n in EPISODE_LANGUAGE:
        if n not in kinds and (episode.get(n) or (obs is not None and isinstance(obs.get(n), str))):
            kinds[n] = "episode_text"
    return kinds


def grid_classes(env, name: str, dtype: str) -> int:
    """Symbol classes of an id grid: the observation space's upper bound + 1 (256 for uint8 without one)."""
    space = getattr(getattr(env, "observation_space", None), "spaces", {}).get(name)
    high = getattr(space, "high", None)
    if high is not None and np.size(high):
        return int(np.max(high)) + 1
    return 256 if dtype in ("uint8", "int8") else 1 << 16


def env_vocabs(env, names: list[str], episodes: int = 200, seed: int = 0, policy: str | None = None,
               max_steps: int = 20_000) -> dict[str, Vocab]:
    """Vocabularies of text fields ``names`` from ``episodes`` episodes of ``env`` (reset here, so pass
    an environment of the training split), at most ``max_steps`` steps in all. ``policy``: "expert"
    (default when the game has one) or "random"."""
    import ldd_envs
    if policy is None:
        policy = "expert" if env.env_id in ldd_envs.EXPERTS else "random"
    pol = ldd_envs.make_policy(policy, env, seed=seed)
    step_names = {f.name for f in env.fields}
    counts = {n: Counter() for n in names}
    steps = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=int(np.random.SeedSequence([seed, i]).generate_state(1)[0]))
        pol.reset(env, seed=seed + i)
        episode = env.episode_values() or {}
        for n in names:
            if n not in step_names:   # episode text: once per episode, as build_vocab counts a dataset
                counts[n].update(tokenize(episode.get(n, obs.get(n))))
        done = False
        while True:
            for n in names:
                if n in step_names:
                    counts[n].update(tokenize(obs.get(n)))
            steps += 1
            if done or steps >= max_steps:
                break
            obs, _, term, trunc, _ = env.step(pol.act(obs, env))
            done = term or trunc
        if steps >= max_steps:
            break
    split = getattr(env, "split", "")
    return {n: Vocab(sorted(c, key=lambda w: (-c[w], w)), n, f"env:{env.env_id}:{split}:seed={seed}")
            for n, c in counts.items()}


def env_fields(env, vocabs: dict[str, Vocab], kinds: dict[str, str], text_len: int = 32,
               episode_text_len: int = 128, commands: dict[str, tuple[int, int]] | None = None
               ) -> dict[str, FieldInfo]:
    """:class:`FieldInfo` of the fields ``kinds`` (name -> kind) of ``env``, as pretraining would
    describe a dataset recorded from it (text lengths as ``PretrainConfig``'s defaults); the text
    fields in ``commands`` (name -> (K, Lc)) as command lists, one command a row."""
    specs = {f.name: f for f in env.fields}
    infos = {}
    for n, kind in kinds.items():
        if n in (commands or {}):
            infos[n] = FieldInfo("text", "int64", tuple(int(x) for x in commands[n]),
                                 vocab_size=len(vocabs[n]))
        elif kind == "episode_text":
            infos[n] = FieldInfo("episode_text", "int64", (int(episode_text_len),), vocab_size=len(vocabs[n]))
        elif kind == "text":
            infos[n] = FieldInfo("text", "int64", (int(text_len),), vocab_size=len(vocabs[n]))
        else:
            s = specs[n]
            integer = np.issubdtype(np.dtype(s.dtype), np.integer)
            classes = grid_classes(env, n, s.dtype) if kind == "grid" and integer else 0
            infos[n] = FieldInfo(s.kind, s.dtype, tuple(s.shape), classes=classes)
    return add_word_tokens(infos, vocabs, specs)  # a word grid shares the text's words


def check_teacher_fields(env, obs: dict[str, Any], fields: dict[str, FieldInfo]) -> dict[str, str]:
    """Raise a ``ValueError`` naming every field a teacher reads that the environment does not give
    (or gives in another shape); returns the constant episode text (fields not in the observation)."""
    specs = {f.name: f for f in env.fields}
    episode = env.episode_values() or {}
    missing, wrong, constants = [], [], {}
    for n, f in fields.items():
        if f.kind == "episode_text":
            if not isinstance(obs.get(n), str):
                if isinstance(episode.get(n), str):
                    constants[n] = episode[n]
                    log.warning("%s: episode text %r is not in the observations; using this episode's %r "
                                "throughout", env.env_id, n, episode[n])
                else:
                    missing.append(n)
        elif n not in specs:
            missing.append(n)
        elif f.kind != "text" and tuple(specs[n].shape) != tuple(f.shape):
            wrong.append(f"{n} (teacher {tuple(f.shape)}, environment {tuple(specs[n].shape)})")
    if missing or wrong:
        parts = ([f"reads {missing}, which the environment does not give"] if missing else []) + \
                ([f"has other shapes for {', '.join(wrong)}"] if wrong else [])
        raise InputError(f"the teacher does not match environment {env.env_id}: it {'; '.join(parts)} "
                         f"(the environment gives {sorted(env_kinds(env, obs))})")
    return constants


def for_agent(env, obs: dict[str, Any] | None = None, teacher=None, vocabs: dict[str, Any] | None = None,
              text_len: int = 32, episode_text_len: int = 128, encoder: str | None = None,
              vocab_episodes: int = 200, seed: int = 0, command_scorer: str = "off",
              command_len: int = 12) -> ObservationConverter:
    """The converter for an agent in ``env`` (of the training split).

    With ``teacher`` (a ``DynamicsModel``): its fields, with ``vocabs`` (the teacher file's
    ``extra["vocabs"]``: ``Vocab`` objects or their ``to_json`` dicts) for its text fields; a
    mismatch with the environment is a ``ValueError`` naming the fields. Without: the fields the
    encoder (``encoder``, else the default for the environment's kinds) wants, vocabularies from
    :func:`env_vocabs` (this resets ``env``; ``text_len`` / ``episode_text_len`` set the token
    positions). ``obs``: an observation of ``env`` (one is taken by a reset when None).

    ``command_scorer`` (auto | on | off; ``ldd-train rl`` passes its ``--command-scorer``, auto): whether
    the agent scores the environment's command list (:func:`scored_commands`: the text encoder's
    ``admissible``). Without a teacher that field becomes ``[K, command_len]`` rows (K = the number of
    actions); with one, whose encoder read the list as one text in pretraining, the field stays so and
    the rows come beside it as ``<field>_rows`` (read from the same observation field). Either way
    ``encoder_settings`` tells the agent's encoder (``command_scorer``, ``command_rows``). ``auto`` and
    ``on`` differ only in that ``on`` refuses an environment or encoder with nothing to score.

    ``teacher`` may also be a whole :class:`Agent` (an agent file of ``--init``, or bc's clone): its
    policy is already made, so its own layout decides (:func:`agent_command_scorer`): rows only where
    it scores commands, under the key it reads them from; ``on`` for a slot head, or ``off`` for a
    scorer, is an ``InputError``; ``encoder_settings`` stays empty."""
    if command_scorer not in ("auto", "on", "off"):
        raise ValueError(f"command_scorer must be auto, on or off, not {command_scorer!r}")
    if obs is None:
        obs, _ = env.reset(seed=seed)
    whole = isinstance(teacher, Agent)
    if whole:
        command_scorer = agent_command_scorer(teacher, command_scorer)
    if teacher is not None:
        fields = dict(teacher.fields)
        constants = check_teacher_fields(env, obs, fields)
        given = {n: v if isinstance(v, Vocab) else Vocab.from_json(v) for n, v in (vocabs or {}).items()}
        missing = [n for n, f in fields.items() if f.kind in TEXT_KINDS and n not in given]
        if missing:
            raise InputError(f"the teacher reads text fields {missing} but carries no vocabulary for them "
                             f"(a teacher file from ldd-train pretrain has them in extra['vocabs'])")
        vocabs_for = {n: given[n] for n, f in fields.items() if f.kind in TEXT_KINDS}
        rows, settings = {}, {}
        flat = {n: f.kind for n, f in fields.items() if len(f.shape) == 1}
        name = getattr(teacher, "encoder_name", "")
        scored = scored_commands(name, flat) if name in ENCODERS and command_scorer != "off" else []
        own = getattr(teacher, "settings", {})
        beside = own.get("command_rows", "") if own.get("command_scorer") else ""
        if scored and (beside or not own.get("command_scorer")):
            # the teacher reads the list as one text, as its dataset stores it; the agent scores the same
            # list as rows, under a key of their own (the key a made encoder reads them from, if it has one)
            n = scored[0]
            key = beside or f"{n}_rows"
            fields[key] = FieldInfo("text", "int64", (int(env.action_space.n), int(command_len)),
                                    vocab_size=len(given[n]))
            vocabs_for[key], rows[key] = given[n], n
            settings = {} if beside else {"command_scorer": True, "command_rows": key}
        conv = ObservationConverter(fields, vocabs_for, constants, rows)
        conv.encoder_settings = {} if whole else settings
        if command_scorer == "on" and not conv.command_fields():
            raise InputError(f"--command-scorer on: the teacher's encoder ({name or 'unknown'}) scores no "
                             f"command list of {env.env_id} (only the text encoder scores ALFWorld's "
                             f"admissible commands)")
        return conv
    kinds = env_kinds(env, obs)
    name = encoder or default_encoder(kinds)
    if name not in ENCODERS:
        raise KeyError(f"unknown encoder {name!r}; known: {sorted(ENCODERS)}")
    wanted = {n: kinds[n] for n in ENCODERS[name].wants(kinds)}
    constants = {}
    episode = env.episode_values() or {}
    for n, k in wanted.items():
        if k == "episode_text" and not isinstance(obs.get(n), str):
            constants[n] = episode[n]
            log.warning("%s: episode text %r is not in the observations; using this episode's %r throughout",
                        env.env_id, n, episode[n])
    scored = scored_commands(name, wanted)
    if command_scorer == "on" and not scored:
        raise InputError(f"--command-scorer on: encoder {name!r} scores no command list that {env.env_id} "
                         f"gives (it reads {sorted(wanted)}); only the text encoder scores commands "
                         f"(ALFWorld's admissible)")
    rows = {n: (int(env.action_space.n), int(command_len)) for n in scored} if command_scorer != "off" else {}
    texts = [n for n, k in wanted.items() if k in TEXT_KINDS]
    built = env_vocabs(env, texts, episodes=vocab_episodes, seed=seed) if texts else {}
    conv = ObservationConverter(env_fields(env, built, wanted, text_len, episode_text_len, rows), built,
                                constants)
    if rows:
        conv.encoder_settings = {"command_scorer": True}
    return conv


def agent_command_scorer(agent: Agent, requested: str) -> str:
    """The ``command_scorer`` a converter for a made ``agent`` (an ``--init`` agent file) must use: "auto"
    where its policy scores commands, "off" where it is a head over the action slots, so no command rows
    are laid out for a policy that never reads them. A trained policy keeps its head, so ``requested``
    "on" for a slot head, or "off" for a scorer, is an ``InputError`` saying so."""
    scores = agent.scored is not None
    if requested == "on" and not scores:
        raise InputError("--command-scorer on: the --init agent's policy is a head over the action slots "
                         "(as ldd-train bc makes it), and a trained policy keeps its head; leave "
                         "--command-scorer at auto (with an agent file it follows the agent: off here)")
    if requested == "off" and scores:
        raise InputError(f"--command-scorer off: the --init agent's policy scores the commands of "
                         f"{agent.scored!r}, and a trained policy keeps its head; leave --command-scorer "
                         f"at auto (with an agent file it follows the agent: on here)")
    return "auto" if scores else "off"


def scored_commands(encoder: str, kinds: dict[str, str]) -> list[str]:
    """The step-text fields among ``kinds`` that encoder ``encoder`` can score as a command list (its
    ``command_fields``: the text encoder's ``admissible``)."""
    return [n for n in getattr(ENCODERS[encoder], "command_fields", ()) if kinds.get(n) == "text"]
