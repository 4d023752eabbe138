"""Train ArmNet with DQN on the panel-centring task.

    python train.py                                  # far view, sigma-delta, fixed 5 frames
    python train.py model=ann seq=variable env=close train.frames=20000
    python train.py -m model=ann,sigma_delta seq=fixed,variable seed=0,1
    python train.py resume=true hydra.run.dir=outputs/<run>

The configuration schema is ``armnet_rl/config.py``; the groups are under ``conf/``.
Bad configuration values exit with code 2 and one line on stderr.
"""
from __future__ import annotations
import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode

from armnet_rl.allocator import tune_malloc
from armnet_rl.cli import exit_on_user_error
from armnet_rl.config import register, validate

register()


def restarted_by_slurm(run_dir) -> bool:
    """A Slurm job that was requeued (preempted, or ``scontrol requeue``) runs again from the
    start of its script; ``SLURM_RESTART_COUNT`` counts those restarts. It resumes from its own
    checkpoint when it wrote one."""
    return (int(os.environ.get("SLURM_RESTART_COUNT") or 0) > 0
            and (Path(run_dir) / "checkpoints" / "last.pt").is_file())


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg) -> None:
    hc = HydraConfig.get()
    job_dir = hc.runtime.output_dir if hc.mode == RunMode.MULTIRUN else None
    if job_dir is not None:
        (Path(job_dir) / "FAILED").unlink(missing_ok=True)  # from an earlier try of this sweep
    summary = None
    with exit_on_user_error(job_dir=job_dir):
        tune_malloc()  # in every launcher's job process
        if not cfg.resume and restarted_by_slurm(hc.runtime.output_dir):
            cfg.resume = True
        if not cfg.resume:  # (a resume validates the run's saved config instead)
            validate(cfg)
        # Imported only now, so that a bad value fails in a second, before TorchRL loads (~5 s).
        from armnet_rl.training import run

        summary = run(cfg, hc.runtime.output_dir)
    if summary == {} and job_dir is not None and os.environ.get("SLURM_JOB_ID"):
        # Stopped by a signal (a requeue or preemption sends SIGTERM) and checkpointed: end the job
        # without a result, so that submitit's launcher waits for the requeued job instead of
        # taking this one as done.
        sys.exit(0)
    if summary:
        print(
            f"{summary['model']}/{summary['seq']}/{summary['env']}: {summary['success_rate']:.1%} of "
            f"{summary['n_starts']} starts centred, mean error {summary['mean_error_cm']:.2f} cm "
            f"(lattice limit {summary['lattice_limit_cm']:.2f} cm), "
            f"{summary['synops_exact_per_decision']:.3g} synaptic ops/decision vs {summary['ann_macs_per_decision']:.3g} ANN MACs"
        )


if __name__ == "__main__":
    try:
        with exit_on_user_error(hydra_errors=True):
            main()
    except KeyboardInterrupt:
        # During collection the run writes a checkpoint itself; this is Ctrl-C while it builds
        # its parts or runs the final evaluation, where last.pt (if any) is already complete.
        print("interrupted: checkpoints/last.pt is kept as it was; continue with "
              "python train.py resume=true hydra.run.dir=<the run>", file=sys.stderr)
        sys.exit(130)
