"""``moto-rl pretrain-gpt``: train Moto-GPT on tokenised episodes (the paper's Eq. 1).

Episodes are tokenised once with the given tokenizer (every frame pair ``dt`` env steps apart;
the ids are kept in ``<out>/tokens_<split>.npz``, keyed by the tokenizer's files and the episode
set, so a resumed run does not tokenise again);
training clips start at any stored frame, take it as the condition ("first") frame, and predict
the motion tokens of the next ``sequence_length`` steps. With probability
``instruction_dropout`` a sample's instruction is replaced by the empty string, so the same model
also gives the instruction-free likelihood that the ranker contrasts against. With
``instruct="success"`` an episode that never succeeds (random jitter, a noisy expert that fails)
is always trained without its instruction: it still teaches the model how motion looks, but only
motion that achieves a task is tied to that task's instruction. With ``paraphrases`` an instructed
sample is trained, with probability ``paraphrase_prob``, on a paraphrase of its instruction.
Held-out episodes give top-1/5/10 motion-token accuracy.

With ``instruction_contrast`` = w > 0, each instructed clip is also scored under a *negative*
instruction, another training task's, and the loss adds ``w * max(0, margin - (lp_own - lp_neg))``:
the clip's mean per-token log-probability under its own words must beat that under the
negative's by ``contrast_margin`` nats. In Meta-World every task has its own start state, so the
first frame alone tells the task and plain likelihood training learns to ignore the
instruction's verb (``benchmarks/instruction_swap.py``); the contrast makes the words matter.
Negatives are drawn among the other training instructions with probability
``softmax(cos / contrast_temperature)`` of the text encoder's (mean-pooled) similarity to the
clip's own: mostly the nearest ones ("close the drawer" for "open the drawer"), the pairs the
scene cannot tell apart. Held-out tasks' instructions are never negatives (they are not in the
training episodes). Evaluation adds ``contrast_acc``: the share of held-out instructed clips
whose own instruction beats the nearest other one.
"""
from __future__ import annotations

import hashlib
import io
import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml

from moto_rl.config import find_preset
from moto_rl.data.dataset import frame_stride, load_episodes
from moto_rl.data.format import Episode
from moto_rl.models.gpt import MotoGPT, MotoGPTConfig
from moto_rl.models.tokenizer import LatentMotionTokenizer
from moto_rl.training.tokenizer_train import _names, select_tasks
from moto_rl.training.trainer import OptimConfig, Trainer, TrainerConfig
from moto_rl.utils.device import resolve_device
from moto_rl.utils.io import atomic_write_bytes, atomic_write_text

logger = logging.getLogger(__name__)
NULL_INSTRUCTION = ""
INSTRUCT = ("all", "success")


@dataclass
class GPTTrainConfig:
    data: str = field(default="data/episodes", metadata={"help": "episode folder (moto-rl collect)"})
    tokenizer: str = field(default="", metadata={"help": "trained tokenizer folder (save_pretrained)"})
    dt: int = field(default=8, metadata={"help": "env steps between frames; the tokenizer's dt"})
    tasks: str = ""
    exclude_tasks: str = ""
    policies: str = ""
    heldout_fraction: float = 0.1
    instruction_dropout: float = field(default=0.1, metadata={"help": "share of samples trained without instruction"})
    instruct: str = field(default="all", metadata={"help": "episodes trained with their instruction: all | "
                                                           "success (failed ones get the null instruction)"})
    eval_clips: int = 512
    init_from: str = ""
    paraphrases: str = field(default="", metadata={"help": "YAML preset or file: canonical instruction -> "
                                                           "list of paraphrases ('' = none)"})
    paraphrase_prob: float = field(default=0.5, metadata={"help": "share of instructed samples trained on "
                                                                  "a paraphrase (when --paraphrases is set)"})
    instruction_contrast: float = field(default=0.0, metadata={"help": "weight of the hinge that makes a clip's "
                                                                       "own instruction explain it better than "
                                                                       "another task's (0 = off)"})
    contrast_margin: float = field(default=0.2, metadata={"help": "nats per token the own instruction must win by"})
    contrast_temperature: float = field(default=0.05, metadata={"help": "negatives ~ softmax(text cosine / T) "
                                                                        "over the other training instructions"})
    model: MotoGPTConfig = field(default_factory=lambda: MotoGPTConfig(act_pred=False))
    train: TrainerConfig = field(default_factory=lambda: TrainerConfig(out="runs/gpt"))
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(lr=5e-4))

    def __post_init__(self) -> None:
        if not 0 <= self.instruction_dropout < 1:
            raise ValueError(f"instruction_dropout must be in [0, 1), got {self.instruction_dropout}")
        if self.instruct not in INSTRUCT:
            raise ValueError(f"unknown instruct {self.instruct!r}; allowed: {list(INSTRUCT)}")
        if not 0 <= self.paraphrase_prob <= 1:
            raise ValueError(f"paraphrase_prob must be in [0, 1], got {self.paraphrase_prob}")
        if self.instruction_contrast < 0:
            raise ValueError(f"instruction_contrast must be >= 0, got {self.instruction_contrast}")
        if self.contrast_margin <= 0:
            raise ValueError(f"contrast_margin must be > 0 nats per token, got {self.contrast_margin}")
        if self.contrast_temperature <= 0:
            raise ValueError(f"contrast_temperature must be > 0, got {self.contrast_temperature}")


def load_paraphrases(name: str) -> dict[str, list[str]]:
    """Read a paraphrase table (a preset under ``configs/`` such as ``paraphrases/metaworld``, or a
    YAML path): ``{canonical instruction: [paraphrase, ...]}``; every entry is checked."""
    path = find_preset(name)
    table = yaml.safe_load(path.read_text())
    if not isinstance(table, dict) or not table:
        raise ValueError(f"paraphrase file {path} must map instructions to lists of paraphrases")
    for key, alts in table.items():
        if not isinstance(key, str) or not key.strip():
            raise ValueError(f"paraphrase file {path}: bad instruction key {key!r}")
        if (not isinstance(alts, list) or not alts
                or any(not isinstance(a, str) or not a.strip() for a in alts)):
            raise ValueError(f"paraphrase file {path}: {key!r} needs a non-empty list of non-empty "
                             f"strings, got {alts!r}")
    return table


def paraphrase(instructions: list[str], table: dict[str, list[str]], prob: float,
               generator: torch.Generator) -> list[str]:
    """Replace each instructed sample's text, with probability ``prob``, by one of its paraphrases
    (uniformly); the null instruction and instructions without paraphrases are kept."""
    out = []
    for s in instructions:
        alts = table.get(s)
        u = torch.rand((), generator=generator).item()
        if alts and u < prob:
            s = alts[int(torch.randint(len(alts), (), generator=generator))]
        out.append(s)
    return out


@torch.no_grad()
def tokenize_episode(tokenizer: LatentMotionTokenizer, ep: Episode, dt: int, batch_size: int = 128) -> np.ndarray:
    """Motion ids of every stored frame pair (i, i + dt/frame_step): (N - k, 8) int16."""
    k = frame_stride(ep, dt)
    n = len(ep.frames) - k
    if n <= 0:
        return np.zeros((0, tokenizer.config.num_queries), np.int16)
    out = []
    for s in range(0, n, batch_size):
        e = min(s + batch_size, n)
        out.append(tokenizer.tokenize(ep.frames[s:e], ep.frames[s + k:e + k]).cpu().numpy())
    return np.concatenate(out).astype(np.int16)


class TokenizedClips:
    """Clips over pre-tokenised episodes: (first frame, instruction, ids (T, 8), mask (T,)).

    ``instruct="success"``: clips of episodes that never succeed carry the null instruction."""

    def __init__(self, episodes: list[Episode], ids: list[np.ndarray], dt: int, steps: int, instruct: str = "all"):
        if instruct not in INSTRUCT:
            raise ValueError(f"unknown instruct {instruct!r}; allowed: {list(INSTRUCT)}")
        self.episodes, self.ids, self.dt, self.steps = episodes, ids, dt, steps
        self.instructions = [ep.instruction if instruct == "all" or ep.success else NULL_INSTRUCTION
                             for ep in episodes]
        self.index = [(e, i) for e, a in enumerate(ids) for i in range(len(a))]
        if not self.index:
            raise ValueError("no clips: episodes are too short for this dt")

    def __len__(self) -> int:
        return len(self.index)

    def get(self, idx: list[int]) -> dict:
        frames, instr, ids, mask = [], [], [], []
        for j in idx:
            e, i = self.index[j]
            ep, a = self.episodes[e], self.ids[e]
            k = frame_stride(ep, self.dt)
            rows = [i + s * k for s in range(self.steps)]
            valid = [r < len(a) for r in rows]
            ids.append(np.stack([a[r] if v else a[-1] for r, v in zip(rows, valid)]))
            mask.append(np.asarray(valid, np.float32))
            frames.append(ep.frames[i])
            instr.append(self.instructions[e])
        return {"frames": torch.from_numpy(np.stack(frames)), "instructions": instr,
                "ids": torch.from_numpy(np.stack(ids).astype(np.int64)),
                "mask": torch.from_numpy(np.stack(mask))}


def clip_log_prob(logits: torch.Tensor, ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``logits`` (B, T, 8, V), ``ids`` (B, T, 8), ``mask`` (B, T) -> (B,) each clip's mean
    log-probability per (unmasked) token."""
    lp = torch.log_softmax(logits.float(), -1).gather(-1, ids.unsqueeze(-1)).squeeze(-1)  # (B, T, 8)
    w = mask.to(lp.dtype).unsqueeze(-1).expand_as(lp)
    return (lp * w).sum((1, 2)) / w.sum((1, 2)).clamp_min(1)


class InstructionNegatives:
    """Negative instructions for the contrast: for a clip of task instruction ``a``, another
    training instruction ``b`` with probability ``softmax_b(cos(a, b) / temperature)``, ``cos`` the
    text encoder's mean-pooled cosine similarity. Both are computed once, on first use: the
    instructions are fixed for the run."""

    def __init__(self, instructions: list[str], temperature: float):
        self.texts = sorted(set(instructions) - {NULL_INSTRUCTION})
        if len(self.texts) < 2:
            raise ValueError(f"instruction_contrast needs at least two training instructions to contrast; "
                             f"the training episodes have {self.texts}")
        self.index = {t: i for i, t in enumerate(self.texts)}
        self.temperature = temperature
        self.cos: torch.Tensor | None = None  # (N, N)
        self._dist: tuple[torch.Tensor, torch.Tensor] | None = None  # probabilities and their row CDFs

    @torch.no_grad()
    def _similarity(self, model: MotoGPT) -> torch.Tensor:
        if self.cos is None:
            feats, mask = model.text_encoder.encode(self.texts)
            m = mask.to(feats.dtype).unsqueeze(-1)
            pooled = torch.nn.functional.normalize((feats * m).sum(1) / m.sum(1).clamp_min(1), dim=-1)
            self.cos = (pooled @ pooled.T).float().cpu()
        return self.cos

    def _distribution(self, model: MotoGPT) -> tuple[torch.Tensor, torch.Tensor]:
        if self._dist is None:
            logits = self._similarity(model) / self.temperature
            probs = torch.softmax(logits.fill_diagonal_(float("-inf")), -1)
            self._dist = probs, probs.cumsum(-1)
        return self._dist

    def probabilities(self, model: MotoGPT) -> torch.Tensor:
        """(N, N): row a = the negative distribution for instruction a (0 on the diagonal)."""
        return self._distribution(model)[0]

    def sample(self, model: MotoGPT, own: list[str], u: torch.Tensor) -> list[str]:
        """One negative per own instruction, drawn by inverse CDF from the uniforms ``u`` (len(own),)."""
        rows = self._distribution(model)[1][[self.index[t] for t in own]]
        picks = torch.searchsorted(rows, u.reshape(-1, 1).to(rows.dtype)).squeeze(-1).clamp_max(len(self.texts) - 1)
        return [self.texts[int(i)] for i in picks]

    def nearest(self, model: MotoGPT, own: list[str]) -> list[str]:
        probs = self.probabilities(model)
        return [self.texts[int(probs[self.index[t]].argmax())] for t in own]


def topk_accuracy(logits: torch.Tensor, ids: torch.Tensor, mask: torch.Tensor, ks=(1, 5, 10)) -> dict[str, float]:
    """``logits`` (B, T, 8, V), ``ids`` (B, T, 8), ``mask`` (B, T) -> masked top-k accuracies."""
    top = logits.topk(max(ks), dim=-1).indices  # (B, T, 8, K)
    hit = top == ids.unsqueeze(-1)
    w = mask.unsqueeze(-1).expand_as(ids).to(logits.dtype)
    return {f"top{k}": float((hit[..., :k].any(-1).to(w.dtype) * w).sum() / w.sum().clamp_min(1)) for k in ks}


class GPTTask:
    def __init__(self, cfg: GPTTrainConfig, train: TokenizedClips, held: TokenizedClips, device: torch.device):
        self.cfg, self.train, self.held, self.device = cfg, train, held, device
        self.paraphrases: dict[str, list[str]] = {}
        if cfg.paraphrases:
            self.paraphrases = load_paraphrases(cfg.paraphrases)
            known = set(train.instructions) - {NULL_INSTRUCTION}
            covered = sorted(known & set(self.paraphrases))
            logger.info("paraphrases for %d of %d training instructions", len(covered), len(known))
            if not covered:
                raise ValueError(f"paraphrase table {cfg.paraphrases!r} has none of the training "
                                 f"instructions (e.g. {sorted(known)[:3]})")
        g = torch.Generator().manual_seed(4321)
        self.eval_index = torch.randperm(len(held), generator=g)[:cfg.eval_clips].tolist()
        self.negatives = (InstructionNegatives(train.instructions, cfg.contrast_temperature)
                          if cfg.instruction_contrast else None)

    def _forward(self, model: MotoGPT, b: dict):
        return model(first_frames=b["frames"].to(self.device), instructions=b["instructions"],
                     latent_motion_ids=b["ids"].to(self.device), latent_mask=b["mask"].to(self.device))

    def batch(self, step: int, generator: torch.Generator) -> dict:
        idx = torch.randint(0, len(self.train), (self.cfg.train.batch_size,), generator=generator).tolist()
        b = self.train.get(idx)
        b["own"] = list(b["instructions"])  # the task's canonical instruction (before dropout / paraphrase)
        drop = torch.rand(len(idx), generator=generator) < self.cfg.instruction_dropout
        b["instructions"] = [NULL_INSTRUCTION if d else s for d, s in zip(drop.tolist(), b["instructions"])]
        if self.paraphrases:
            b["instructions"] = paraphrase(b["instructions"], self.paraphrases, self.cfg.paraphrase_prob,
                                           generator)
        if self.negatives is not None:
            b["contrast_u"] = torch.rand(len(idx), generator=generator)  # one per clip, dropped or not
        return b

    def _contrast(self, model: MotoGPT, b: dict, out, nearest: bool = False):
        """(lp_own - lp_neg) per clip of ``b`` that is instructed with a training task's
        instruction (an empty tensor when there is none); negatives sampled, or the nearest."""
        sel = [i for i, t in enumerate(b["instructions"])
               if t != NULL_INSTRUCTION and b["own"][i] in self.negatives.index]
        if not sel:
            return torch.zeros(0, device=self.device)
        own = [b["own"][i] for i in sel]
        negatives = (self.negatives.nearest(model, own) if nearest
                     else self.negatives.sample(model, own, b["contrast_u"][sel]))
        ids, mask = b["ids"][sel].to(self.device), b["mask"][sel].to(self.device)
        neg = model(first_frames=b["frames"][sel].to(self.device), instructions=negatives,
                    latent_motion_ids=ids, latent_mask=mask)
        return clip_log_prob(out.motion_logits[sel], ids, mask) - clip_log_prob(neg.motion_logits, ids, mask)

    def loss(self, model: MotoGPT, b: dict):
        out = self._forward(model, b)
        metrics = {"motion_ce": out.loss_motion.item()}
        if self.negatives is None:
            return out.loss, metrics
        gap = self._contrast(model, b, out)
        if not len(gap):
            return out.loss, metrics
        hinge = torch.relu(self.cfg.contrast_margin - gap).mean()
        metrics.update(contrast_hinge=hinge.item(), contrast_gap=gap.mean().item())
        return out.loss + self.cfg.instruction_contrast * hinge, metrics

    def after_step(self, model, step: int) -> dict[str, float]:
        return {}

    @torch.no_grad()
    def evaluate(self, model: MotoGPT) -> dict[str, float]:
        sums, n, ce, wins = {}, 0.0, 0.0, []
        for s in range(0, len(self.eval_index), 64):
            b = self.held.get(self.eval_index[s:s + 64])
            out = self._forward(model, b)
            w = float(b["mask"].sum())
            for k, v in topk_accuracy(out.motion_logits, b["ids"].to(self.device), b["mask"].to(self.device)).items():
                sums[k] = sums.get(k, 0.0) + v * w
            ce += out.loss_motion.item() * w
            n += w
            if self.negatives is not None:  # held-out clips carry their canonical instruction
                wins.extend((self._contrast(model, {**b, "own": b["instructions"]}, out, nearest=True) > 0).tolist())
        res = {**{k: v / n for k, v in sums.items()}, "motion_ce": ce / n}
        if wins:
            res["contrast_acc"] = float(np.mean(wins))
        return res


def tokenize_episodes(tokenizer: LatentMotionTokenizer, episodes: list[Episode], dt: int) -> list[np.ndarray]:
    from tqdm import tqdm

    return [tokenize_episode(tokenizer, ep, dt) for ep in tqdm(episodes, desc="tokenize", unit="ep",
                                                               mininterval=10)]


def token_cache_key(tokenizer_dir: str | Path, episodes: list[Episode], dt: int) -> str:
    """sha256 over the tokenizer's files, ``dt`` and each episode's identity, length and end frames:
    the cached ids are reused only for exactly this tokenizer and these episodes."""
    h = hashlib.sha256()
    for name in ("config.json", "model.safetensors"):
        h.update((Path(tokenizer_dir) / name).read_bytes())
    h.update(json.dumps([dt] + [[ep.meta.get("task"), ep.meta.get("policy"), ep.meta.get("seed"),
                                 len(ep.frames)] for ep in episodes], default=str).encode())
    for ep in episodes:  # and their first and last frames, in case two sets share names and lengths
        h.update(ep.frames[0].tobytes())
        h.update(ep.frames[-1].tobytes())
    return h.hexdigest()


def cached_tokenize(tokenizer: LatentMotionTokenizer, tokenizer_dir: str | Path, episodes: list[Episode],
                    dt: int, path: Path) -> list[np.ndarray]:
    """Tokenise ``episodes``, or read their ids back from ``path`` (written atomically after the
    first tokenisation), so a resumed or repeated run does not tokenise again."""
    key = token_cache_key(tokenizer_dir, episodes, dt)
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) == key and int(z["n"]) == len(episodes):
                logger.info("token ids read from %s", path)
                return [z[f"e{i}"] for i in range(len(episodes))]
        logger.info("token cache %s is for another tokenizer or episode set: tokenising again", path)
    ids = tokenize_episodes(tokenizer, episodes, dt)
    buf = io.BytesIO()
    np.savez(buf, key=np.array(key), n=np.array(len(ids)), **{f"e{i}": a for i, a in enumerate(ids)})
    atomic_write_bytes(path, buf.getvalue())
    return ids


def run(cfg: GPTTrainConfig) -> dict:
    if not cfg.tokenizer:
        raise ValueError("--tokenizer DIR is required (a folder written by moto-rl pretrain-tokenizer)")
    device = resolve_device(cfg.train.device)
    if cfg.train.threads:
        torch.set_num_threads(cfg.train.threads)
    torch.manual_seed(cfg.train.seed)
    tokenizer = LatentMotionTokenizer.from_pretrained(cfg.tokenizer, device=device)
    tasks = select_tasks(cfg.data, cfg.tasks, cfg.exclude_tasks)
    policies = _names(cfg.policies)
    splits = {}
    for split in ("train", "heldout"):
        eps = load_episodes(cfg.data, split, cfg.heldout_fraction, tasks=tasks, policies=policies)
        ids = cached_tokenize(tokenizer, cfg.tokenizer, eps, cfg.dt, Path(cfg.train.out) / f"tokens_{split}.npz")
        splits[split] = TokenizedClips(eps, ids, cfg.dt,
                                       cfg.model.sequence_length, cfg.instruct)
        unlabelled = sum(i == NULL_INSTRUCTION for i in splits[split].instructions)
        if split == "train" and unlabelled == len(eps):
            raise ValueError(f"instruct={cfg.instruct!r} leaves no training episode with an instruction: none of "
                             f"the {len(eps)} episodes succeeds (dm_control episodes never do); use instruct='all'")
        logger.info("gpt %s: %d episodes (%d trained without instruction), %d clips", split, len(eps),
                    unlabelled, len(splits[split]))
    del tokenizer
    model = MotoGPT.from_pretrained(cfg.init_from) if cfg.init_from else MotoGPT(cfg.model)
    model.to(device)
    trainer = Trainer(model, GPTTask(cfg, splits["train"], splits["heldout"], device), cfg.train, cfg.optim,
                      run_config=asdict(cfg))
    report = trainer.fit()
    final = Path(cfg.train.out) / "final"
    model.save_pretrained(final)
    atomic_write_text(final / "training.json", json.dumps({"dt": cfg.dt, "data": cfg.data,
                                                           "exclude_tasks": cfg.exclude_tasks}, indent=2))
    return report
