"""What a training run logs besides its CSVs: TensorBoard events (always) and W&B (offline, opt-in).

TensorBoard, under ``<run>/tb/`` (``tensorboard --logdir runs``):

- every column of every CSV row the trainer writes (``metrics.csv``, ``eval.csv``,
  ``curriculum.csv``) as the scalar ``<csv stem>/<column>`` at step = the row's ``frames``
  (TensorBoard stores scalars as float32: the CSV keeps the full values), and the final
  evaluation's means as ``final_eval/<metric>``;
- the learning curve: a custom-scalars chart "learning curve / capture rate" of the evaluations'
  capture rate (``eval/capture_rate``), the training episodes' (``metrics/train_capture_rate``),
  the curriculum's phase evaluations' and the final one's;
- the resolved config as text (``config``, YAML) and as hyperparameters (the HParams tab, one
  entry per dotted key, against the capture-rate metrics).

A resumed run purges the events written after its checkpoint (``purge_step``), as the trainer
drops those CSV rows, so TensorBoard shows one history.

W&B (``logging.wandb: offline``, the ``wandb`` extra): the same rows and the config, in offline mode
only (nothing leaves the machine; ``wandb sync <run>/wandb/offline-run-*`` uploads later), under a
run id kept in ``<run>/wandb/run_id`` so a resumed run continues the same W&B run.
"""
from __future__ import annotations

import math
import sys
import uuid
from pathlib import Path

import yaml

#: scalars the HParams tab shows against the hyperparameters, and the learning-curve chart's lines
CAPTURE_TAGS = ["eval/capture_rate", "metrics/train_capture_rate", "curriculum/capture_rate",
                "final_eval/capture_rate"]
WANDB_MODES = ("off", "offline")


def flatten(d: dict, prefix: str = "") -> dict:
    """Nested config dict -> {dotted key: int | float | str | bool} (lists and None as text)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        else:
            out[key] = str(v)
    return out


def numeric(row: dict) -> dict:
    """The row's numeric columns as floats (bools as 0 / 1)."""
    return {k: float(v) for k, v in row.items() if isinstance(v, (bool, int, float))}


class RunLogger:
    def __init__(self, run_dir: str | Path, config: dict, frames: int, resumed: bool, wandb: str = "off"):
        self.run_dir = Path(run_dir)
        self.tb = self.wandb = None
        if wandb == "offline":  # first: a missing wandb package stops the run before anything is opened
            self.wandb = self._open_wandb(config)
        try:
            from torch.utils.tensorboard import SummaryWriter
            from torch.utils.tensorboard.summary import hparams
        except ImportError:  # tensorboard is a base dependency; a broken install still trains
            print("note: torch.utils.tensorboard does not import (install the tensorboard package); "
                  "no TensorBoard events, CSVs only", file=sys.stderr)
        else:
            # resumed: hide what was logged after the checkpoint (those CSV rows are dropped too)
            self.tb = SummaryWriter(str(self.run_dir / "tb"), purge_step=frames + 1 if resumed else None)
            text = yaml.safe_dump(config, sort_keys=False)
            self.tb.add_text("config", "\n".join("    " + line for line in text.splitlines()), frames)
            for summary in hparams(flatten(config), {tag: math.nan for tag in CAPTURE_TAGS}):
                self.tb.file_writer.add_summary(summary, frames)
            self.tb.add_custom_scalars({"learning curve": {"capture rate": ["Multiline", CAPTURE_TAGS]}})

    def _open_wandb(self, config: dict):
        try:
            import wandb
        except ImportError:
            raise ValueError("logging.wandb = offline needs the wandb package: pip install 'dualcl[wandb]'") from None
        folder = self.run_dir / "wandb"
        folder.mkdir(parents=True, exist_ok=True)
        id_file = folder / "run_id"
        if not id_file.exists():
            id_file.write_text(uuid.uuid4().hex[:12] + "\n")
        run = wandb.init(mode="offline", dir=str(self.run_dir), project="dualcl", name=self.run_dir.name,
                         id=id_file.read_text().strip(), resume="allow", config=config,
                         settings=wandb.Settings(mode="offline", silent=True, console="off", save_code=False,
                                                 disable_git=True))
        run.define_metric("frames")
        run.define_metric("*", step_metric="frames")  # W&B's x axis: frames, as the CSVs and TensorBoard
        return run

    def log_row(self, name: str, row: dict) -> None:
        """One CSV row (``name`` = the CSV's file name) at step ``row["frames"]``."""
        stem, values = Path(name).stem, numeric(row)
        self.log(stem, values, int(row["frames"]))

    def log(self, prefix: str, values: dict, frames: int) -> None:
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{prefix}/{k}", v, frames)
        if self.wandb is not None:
            self.wandb.log({"frames": frames, **{f"{prefix}/{k}": v for k, v in values.items()}})

    def flush(self) -> None:
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
            self.tb = None
        if self.wandb is not None:
            self.wandb.finish()
            self.wandb = None
