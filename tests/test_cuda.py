"""The CUDA path: same env on the GPU as on the CPU. Skipped where no GPU is present; run
`benchmarks/gpu_check.sh` on a machine with one."""
import pytest
import torch

from dualcl.env.pursuit import PursuitEvasionEnv
from dualcl.env.scenarios import TrainingTaskSampler

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


@cuda
def test_cuda_step_matches_cpu():
    tasks = TrainingTaskSampler().sample(64, torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(1)
    actions = [torch.rand(64, 4, 4, generator=g) * 2 - 1 for _ in range(50)]
    out = {}
    for dev in ("cpu", "cuda"):
        env = PursuitEvasionEnv(64, device=dev)
        env.reset(tasks.to(dev))
        for a in actions:
            step = env.step(a.to(dev))
        out[dev] = step.obs.cpu()
    # float32 on two devices: agreement to rounding over 50 steps, not bit for bit
    assert torch.allclose(out["cpu"], out["cuda"], atol=1e-3)


@cuda
def test_cuda_sampler_and_auto_reset():
    device = torch.device("cuda")
    env = PursuitEvasionEnv(128, device=device, task_sampler=TrainingTaskSampler(device=device))
    env.config.episode_length = 5
    env.reset()
    for _ in range(6):
        out = env.step(torch.zeros(128, 4, 4, device=device))
    assert out.obs.device.type == "cuda" and env.t.max().item() == 1
