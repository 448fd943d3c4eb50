"""The held-out evaluation's report (benchmarks/pocket_eval.py): every row of its table, NaN
shown as '-', errors to three significant digits, the reference rows left out of the recall."""

import importlib.util
import math
import sys
from pathlib import Path

import pandas as pd

from tadpol.rewards.pocket.captions import rules_for
from tadpol.rewards.pocket.evaluate import CAPTION_REFERENCE, TIE_BROKEN_REFERENCE

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "pocket_eval.py"
spec = importlib.util.spec_from_file_location("pocket_eval", SCRIPT)
pocket_eval = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = pocket_eval
spec.loader.exec_module(pocket_eval)


def test_the_report_has_a_row_per_table_row_and_a_recall_row_per_model():
    rules = rules_for("hopper")
    row = {"variant": "pair", "camera": "raised", "noise_level": 450, "noise_draws": 1, "frames": 100,
           "accuracy": 0.876, "chance": 0.25, "caption effect (median |mse_u - mse_c|)": 0.000595,
           "median mse": 0.05041}
    for m in rules.measures:
        row[f"{m.name} raw"], row[f"{m.name} contrastive"] = 0.5, math.nan
    for caption in rules.captions:
        row[f"recall: {caption}"] = 0.8
    table = pd.DataFrame([{**row, "model": "hopper-pair"}, {**row, "model": CAPTION_REFERENCE}])
    table.loc[0, f"recall: {rules.captions[0]}"] = math.nan  # no frame of that caption
    text = pocket_eval.markdown_report(table, "hopper", "python benchmarks/pocket_eval.py --env hopper", 12.4)
    lines = text.splitlines()
    assert lines[0] == "# Pocket model evaluation: hopper, held-out frames"
    assert lines[2] == "command: `python benchmarks/pocket_eval.py --env hopper` (12 s)"
    main = [line for line in lines if line.startswith("| hopper-pair | raised |")]
    assert len(main) == 1 and len([line for line in lines if line.startswith(f"| {CAPTION_REFERENCE} |")]) == 1
    cells = main[0].strip("|").split(" | ")
    # model, camera, level, draws, frames, accuracy, chance, then (raw, contrastive) per measure.
    assert cells[5:7] == ["0.88", "0.25"]
    assert cells[7:7 + 2 * len(rules.measures):2] == ["0.50"] * len(rules.measures)
    assert cells[8:8 + 2 * len(rules.measures):2] == ["-"] * len(rules.measures)
    assert [c.strip() for c in cells[-2:]] == ["0.000595", "0.0504"]
    recall = _table_after(lines, "Per-caption recall")
    assert recall[0] == "| model | noise_level | noise_draws | " + " | ".join(rules.captions) + " |"
    assert recall[2] == "| hopper-pair | 450 | 1 | - | " + " | ".join(["0.80"] * (len(rules.captions) - 1)) + " |"
    assert len(recall) == 3  # the reference row has no recall of its own
    # A table without the separation columns (an evaluation made before them) has no such tables.
    assert not [line for line in lines if line.startswith(("Per-caption separation", "Each measure's"))]


def test_the_report_gives_each_models_separation_and_the_correlations_it_would_reach_separated():
    rules = rules_for("dog-stand")
    row = {"variant": "pair", "camera": "profile", "noise_level": 450, "noise_draws": 1, "frames": 100,
           "accuracy": 0.8, "chance": 0.2, "caption effect (median |mse_u - mse_c|)": 0.0007, "median mse": 0.03}
    for m in rules.measures:
        row[f"{m.name} raw"], row[f"{m.name} contrastive"], row[f"{m.name} separated"] = 0.1, 0.4, 0.48
        row[f"{m.name} contrastive 5%"], row[f"{m.name} contrastive 95%"] = 0.33, 0.471
    for caption in rules.captions:
        row[f"recall: {caption}"], row[f"separation: {caption}"] = 0.8, 0.966
    table = pd.DataFrame([{**row, "model": "dog-stand-pair"},
                          {**row, "model": TIE_BROKEN_REFERENCE, "noise_level": "-", "noise_draws": "-",
                           **{f"{m.name} separated": 0.53 for m in rules.measures},
                           **{f"separation: {c}": 1.0 for c in rules.captions}}])
    lines = pocket_eval.markdown_report(table, "dog-stand", "python benchmarks/pocket_eval.py", 1.0).splitlines()
    separation = _table_after(lines, "Per-caption separation")
    assert separation[0] == "| model | noise_level | noise_draws | " + " | ".join(rules.captions) + " |"
    assert separation[2:] == ["| dog-stand-pair | 450 | 1 | " + " | ".join(["0.97"] * len(rules.captions)) + " |"]
    separated = _table_after(lines, "Each measure's contrastive correlation if its caption were separated")
    assert separated[0] == "| model | noise_level | noise_draws | " + " | ".join(
        f"{m.name} separated" for m in rules.measures) + " |"
    n = len(rules.measures)
    assert separated[2:] == ["| dog-stand-pair | 450 | 1 | " + " | ".join(["0.48"] * n) + " |",
                             f"| {TIE_BROKEN_REFERENCE} | - | - | " + " | ".join(["0.53"] * n) + " |"]
    # The intervals: the models' rows only (a reference has no frames to resample).
    intervals = _table_after(lines, "Each measure's contrastive correlation with its 90% interval")
    assert intervals[0] == "| model | noise_level | noise_draws | " + " | ".join(m.name for m in rules.measures) + " |"
    assert intervals[2:] == ["| dog-stand-pair | 450 | 1 | " + " | ".join(["0.40 (0.33 to 0.47)"] * n) + " |"]


def _table_after(lines: list[str], heading: str) -> list[str]:
    """The markdown table under the line that starts with `heading`."""
    start = next(i for i, line in enumerate(lines) if line.startswith(heading)) + 2
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return lines[start:end]


def test_an_env_without_a_pocket_model_is_one_line_and_exit_2(capsys, tmp_path):
    out = tmp_path / "eval.md"
    assert pocket_eval.main(["--env", "inverted-double-pendulum", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("benchmarks/pocket_eval.py: error: no pocket model for inverted-double-pendulum; "
                          "pocket models have caption rules")
    assert "\n" not in err and not out.exists()
