"""Build the command reference (reference/cli.md) from each verb's own `--help`, when the site is built.

Run by mkdocs-gen-files (mkdocs.yml). One child Python process calls `vtp.cli.main()` for every verb with
`sys.argv = ["vtp", VERB..., "--help"]`, exactly as the console script does, and captures what it prints; the
help text is never copied by hand. The build fails if a verb's help fails, or if `vtp` has a command that
VERBS below does not cover.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = "reference/cli.md"
EDIT = "docs/gen_cli_reference.py"
WIDTH = "100"  # argparse wraps its help to $COLUMNS

# (verb, what it is for); the order of the page
VERBS = [
    ("", "the list of commands"),
    ("data", "simulate the soft finger and write webdataset shards"),
    ("data verify", "check a dataset's shards against dataset.json"),
    ("data merge", "add recorded control episodes to a dataset's training split"),
    ("data floor", "the next-force error the scene leaves to chance"),
    ("data preview", "a PNG strip of one episode"),
    ("data import", "another robot's episodes (HDF5, npz) into a vtp dataset, by a mapping"),
    ("data export", "a vtp dataset out as HDF5 or npz episodes"),
    ("baselines", "fit and score the baselines of a dataset"),
    ("fit", "train a model (LightningCLI)"),
    ("validate", "score a checkpoint on the validation split (LightningCLI)"),
    ("test", "score a checkpoint on the test split, beside the baselines (LightningCLI)"),
    ("predict", "write a checkpoint's predictions (LightningCLI)"),
    ("export", "a checkpoint as one ONNX or TorchScript file"),
    ("compare", "finished runs side by side"),
    ("data-curve", "test RMSE against training samples"),
    ("analyze latent", "the latent-space analysis of a checkpoint (Fig. 4, Table 1)"),
    ("analyze generative", "the generative probes of a checkpoint (Fig. 5)"),
    ("sweep", "run an Optuna study of fits"),
    ("report", "the paper's RMSE figure and MI table from a study"),
    ("control", "model-predictive control in the data scene"),
]

CHILD = r"""
import contextlib, io, json, os, sys
from vtp.cli import COMMANDS, LIGHTNING, main

result, verbs = sys.argv[1], json.loads(sys.argv[2])
out = {"_commands": sorted(set(COMMANDS) | set(LIGHTNING))}
for verb in verbs:
    sys.argv = ["vtp", *verb.split(), "--help"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            code = main()
        except SystemExit as stop:
            code = stop.code
    out[verb] = {"code": code or 0, "text": buf.getvalue()}
with open(result, "w") as fh:
    json.dump(out, fh)
"""


def anchor(verb: str) -> str:
    return "vtp" if not verb else "vtp-" + verb.replace(" ", "-")


def collect() -> dict:
    env = {**os.environ, "COLUMNS": WIDTH, "NO_COLOR": "1", "PYTHONWARNINGS": "ignore"}
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "help.json"
        proc = subprocess.run([sys.executable, "-c", CHILD, str(result), json.dumps([v for v, _ in VERBS])],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
        if proc.returncode or not result.is_file():
            raise RuntimeError(f"collecting `vtp VERB --help` failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        helps = json.loads(result.read_text())
    failed = [v for v, _ in VERBS if helps[v]["code"] != 0]
    if failed:
        raise RuntimeError(f"`vtp VERB --help` failed for {failed}: " + " | ".join(helps[v]["text"][-500:] for v in failed))
    missing = sorted(set(helps["_commands"]) - {v.split()[0] for v, _ in VERBS if v})
    if missing:
        raise RuntimeError(f"vtp has commands the CLI reference does not cover: {missing} (add them to VERBS in {EDIT})")
    return helps


def page() -> str:
    helps = collect()
    out = ["# Commands", "",
           "Every verb of `vtp`, with the help it prints itself: this page is generated from `vtp VERB --help` "
           f"when the site is built (`{EDIT}`), so it matches the installed code.", "",
           "| command | what it does |", "| --- | --- |"]
    out += [f"| [`vtp {verb}`](#{anchor(verb)}) | {what} |" if verb else f"| [`vtp`](#vtp) | {what} |"
            for verb, what in VERBS]
    out.append("")
    for verb, what in VERBS:
        title = f"vtp {verb}" if verb else "vtp"
        text = "\n".join(line.rstrip() for line in helps[verb]["text"].strip("\n").splitlines())
        out += [f"## `{title}` {{#{anchor(verb)}}}", "", what[0].upper() + what[1:] + ".", "",
                "```text", f"$ {title} --help", text, "```", ""]
    return "\n".join(out)


if __name__ == "<run_path>":  # mkdocs-gen-files runs the script with runpy.run_path
    import mkdocs_gen_files

    with mkdocs_gen_files.open(PAGE, "w") as fh:
        fh.write(page())
    mkdocs_gen_files.set_edit_path(PAGE, EDIT)
elif __name__ == "__main__":  # by hand: python docs/gen_cli_reference.py > /tmp/cli.md
    sys.stdout.write(page())
