"""Does the pocket model know its captions? Held-out frames from fresh seeds, per noise level.

For each committed pocket model of the env (one frame, two frames) and the same architecture
with random weights: the accuracy of picking a frame's true caption by the highest reward, and
the Spearman rank correlations of each caption's reward with the state quantity it names
(raw = the paper's exp(-kappa * mse), contrastive = mse_uncond - mse_cond), all through the
TADPol reward code (tadpol/rewards/pocket/evaluate.py).

    python benchmarks/pocket_eval.py --env hopper --out results/local/pocket_eval.md
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

# Columns of errors (around 1e-3): three significant digits, not two decimals.
SMALL_NUMBERS = ("caption effect (median |mse_u - mse_c|)", "median mse")


def model_labels(paths: list[str]) -> dict[str, str]:
    """A table label per model folder: its name, or its path where two folders share a name
    (a remade model beside the committed one must not replace it in the table)."""
    names = [Path(p).name for p in paths]
    return {(name if names.count(name) == 1 else str(p)): str(p) for name, p in zip(names, paths)}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="hopper")
    p.add_argument("--models", nargs="*", default=None, help="pocket folders (default: the committed ones)")
    p.add_argument("--frames", type=int, default=3000, help="held-out frames to collect")
    p.add_argument("--per-caption", type=int, default=450, help="frames scored per caption (balanced)")
    p.add_argument("--noise-levels", type=int, nargs="+", default=[300, 450, 600])
    p.add_argument("--noise-draws", type=int, nargs="+", default=[1],
                   help="rows with the errors averaged over this many source-noise draws (1: the training reward)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="markdown table (a .csv beside it)")
    return p.parse_args(argv)


def models_to_score(args: argparse.Namespace) -> dict[str, str]:
    """{table label: folder}: the folders given, else the env's committed pocket models."""
    from tadpol.rewards.pocket import VARIANTS, model_for

    if args.models:
        return model_labels(args.models)
    return {f"{args.env}-{v}": model_for(args.env, v) for v in VARIANTS if model_for(args.env, v)}


def score_with_random_twins(folders: dict[str, str], args: argparse.Namespace):
    """The evaluation table of every model and of its random-weights twin (same architecture and
    card, weights drawn afresh: the bar a trained model has to clear)."""
    from tadpol.rewards.pocket.evaluate import evaluate, random_control

    with tempfile.TemporaryDirectory() as tmp:
        folders = dict(folders)
        for name, folder in list(folders.items()):
            folders[f"{name} (random weights)"] = str(random_control(folder, Path(tmp) / f"{name}-random"))
        return evaluate(folders, args.env, n_frames=args.frames, per_caption=args.per_caption,
                        noise_levels=tuple(args.noise_levels), seed=args.seed, draws=tuple(args.noise_draws))


def how_to_read(env: str, chance: float) -> str:
    """The paragraph under the command: what each column and reference row means."""
    from tadpol.rewards.pocket.captions import rules_for
    from tadpol.rewards.pocket.evaluate import CAPTION_REFERENCE, TIE_BROKEN_REFERENCE

    level_height = any(m.name == "standing~level height" for m in rules_for(env).measures)
    return ("Held-out frames from fresh seeds, class-balanced; every frame scored under every caption with the "
            "same per-frame source noise. accuracy: the highest-reward caption is the true one (chance "
            f"{chance:.2f}). Columns `a~b`: Spearman rank correlation of caption a's reward with "
            "state quantity b, for the raw reward exp(-kappa mse) and the contrastive mse_u - mse_c. "
            "`lean` is the torso pitch, which one frame can show in place of speed; `pitch` the dog's torso pitch, "
            "`abs(roll)` the magnitude of its torso roll (0 upright, pi on its back). The row "
            f"`{CAPTION_REFERENCE}` is a reference: the correlations of a reward that knows each frame's caption and "
            "nothing else (a model passes it where its reward follows the quantity within a caption); "
            f"`{TIE_BROKEN_REFERENCE}` the same reward with its ties broken at random (a continuous reward "
            "that separates the captions perfectly and orders nothing within a caption). "
            "`noise_draws`: the errors averaged over that many source-noise draws per frame "
            "(1 is the reward training uses)."
            + (" `standing~level height` reads torso height on the level frames only (|pitch| and |roll| under the "
               "rules' upright bound), where height tells standing from lying; `hind legs~pitch, rising` reads torso "
               "pitch on frames of a probe of their own, the dog rising kinematically from standing onto its hind "
               "legs and lowering itself again, every frame captioned or not (the poses between the two captions "
               "have none), which `frames` does not count." if level_height else ""))


def cell(value, column: str) -> str:
    """A table cell: '-' for a correlation or recall that has no value (NaN: a constant reward, or
    no frame of a caption), errors to three significant digits, other numbers to two decimals."""
    if isinstance(value, float) and value != value:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}" if column in SMALL_NUMBERS else f"{value:.2f}"
    return str(value)


def markdown_report(table, env: str, command: str, seconds: float) -> str:
    """The evaluation as markdown: the command, how to read it, one row per model, noise level
    and draw count, then each model's per-caption recall and separation, and the correlations its
    ordering would reach with its captions separated perfectly (where the table holds them)."""
    from tadpol.rewards.pocket.captions import rules_for
    from tadpol.rewards.pocket.evaluate import CAPTION_REFERENCE, TIE_BROKEN_REFERENCE

    measures = rules_for(env).measures
    cols = ["model", "camera", "noise_level", "noise_draws", "frames", "accuracy", "chance",
            *[f"{m.name} {form}" for m in measures for form in ("raw", "contrastive")],
            "caption effect (median |mse_u - mse_c|)", "median mse"]
    lines = [f"# Pocket model evaluation: {env}, held-out frames", "",
             f"command: `{command}` ({seconds:.0f} s)", "",
             how_to_read(env, table["chance"].iloc[0]), "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for row in table.itertuples(index=False):
        d = dict(zip(table.columns, row))
        lines.append("| " + " | ".join(cell(d[c], c) for c in cols) + " |")
    recall = [c for c in table.columns if c.startswith("recall: ")]
    lines += ["", "Per-caption recall (the share of a caption's frames whose highest reward is that caption):", ""]
    models = table[~table["model"].isin((CAPTION_REFERENCE, TIE_BROKEN_REFERENCE))]
    lines += per_model_rows(models, recall, "recall: ")
    separation = [c for c in table.columns if c.startswith("separation: ")]
    if separation:
        lines += ["", "Per-caption separation (the share of (frame of the caption, frame of another caption) pairs "
                  "whose contrastive reward for that caption ranks its own frame higher: 0.5 is chance, 1 every own "
                  "frame above every other, as both reference rows do):", ""]
        lines += per_model_rows(models, separation, "separation: ")
    separated = [f"{m.name} separated" for m in measures if f"{m.name} separated" in table.columns]
    if separated:
        lines += ["", "Each measure's contrastive correlation if its caption were separated perfectly (the caption's "
                  "frames lifted above all others, the model's order kept within both groups), beside the "
                  "reference rows: what the model's ordering of frames reaches, apart from how well it tells its "
                  "caption's frames from the rest:", ""]
        lines += per_model_rows(table, separated, "")
    intervals = [m.name for m in measures if f"{m.name} contrastive 5%" in table.columns]
    if intervals:
        lines += ["", "Each measure's contrastive correlation with its 90% interval over resamples of the held-out "
                  "episodes (whole episodes drawn with replacement, 1000 times: a frame's neighbours in its "
                  "episode are alike), how far another draw of held-out frames could move it:", "",
                  "| model | noise_level | noise_draws | " + " | ".join(intervals) + " |",
                  "|" + "---|" * (3 + len(intervals))]
        for _, d in models.iterrows():
            lines.append(f"| {d['model']} | {d['noise_level']} | {d['noise_draws']} | " + " | ".join(
                f"{cell(d[f'{n} contrastive'], '')} ({cell(d[f'{n} contrastive 5%'], '')} to "
                f"{cell(d[f'{n} contrastive 95%'], '')})" for n in intervals) + " |")
    for m in measures:
        profile = [c for c in table.columns if c.startswith(f"{m.name} at ")]
        if profile:
            lines += ["", f"`{m.name}` along its quantity: the mean rank percentile of the `{m.caption}` "
                      f"contrastive reward (0 lowest, 1 highest of the measure's frames) over the frames in each "
                      f"bin of {m.quantity} (rad); a reward an agent can climb rises from bin to bin:", ""]
            lines += per_model_rows(table, profile, f"{m.name} at ")
    return "\n".join(lines) + "\n"


def per_model_rows(table, columns: list[str], prefix: str) -> list[str]:
    """A table of `columns` (headed without `prefix`), one row per row of `table`."""
    lines = ["| model | noise_level | noise_draws | " + " | ".join(c[len(prefix):] for c in columns) + " |",
             "|" + "---|" * (3 + len(columns))]
    for _, d in table.iterrows():
        lines.append(f"| {d['model']} | {d['noise_level']} | {d['noise_draws']} | "
                     + " | ".join(cell(d[c], c) for c in columns) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    from tadpol.errors import exit_status

    return exit_status(lambda: _evaluate(argv), "benchmarks/pocket_eval.py")


def _evaluate(argv) -> int:
    args = parse_args(argv)
    from tadpol.errors import TadpolError

    if min(args.noise_draws) < 1:
        raise TadpolError(f"--noise-draws must be 1 or more, got {min(args.noise_draws)}")
    import torch

    from tadpol.io import atomic_path, write_text
    from tadpol.rewards.pocket import how_to_make

    torch.set_num_threads(args.threads)
    folders = models_to_score(args)
    if not folders:
        raise TadpolError(f"no pocket model for {args.env}; {how_to_make(args.env)}")
    started = time.time()
    table = score_with_random_twins(folders, args)
    command = "python benchmarks/pocket_eval.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = markdown_report(table, args.env, command, time.time() - started)
    print(text)
    if args.out:
        write_text(args.out, text)
        with atomic_path(args.out.with_suffix(".csv")) as tmp:
            table.to_csv(tmp, index=False)
        print(f"wrote {args.out} and {args.out.with_suffix('.csv')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
