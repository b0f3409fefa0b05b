"""The latent plan's per-dimension standardisation (`plan_normalization: standard`)."""

from __future__ import annotations

import pytest
import torch

from lerobot_mimicplay.policies.mimicplay.plan_normalizer import STD_FLOOR_FRACTION, PlanStandardizer


def gathered(batches: list[torch.Tensor], steps: int) -> PlanStandardizer:
    norm = PlanStandardizer(batches[0].shape[-1], steps)
    norm.train()
    for batch in batches:
        norm(batch)
    return norm


def test_statistics_are_the_exact_moments_of_the_first_batches_only():
    torch.manual_seed(0)
    scale = torch.tensor([0.5, 2.0, 5.0, 1.0])
    offset = torch.tensor([3.0, -1.0, 10.0, 0.0])
    batches = [torch.randn(4, 10, 4) * scale + offset for _ in range(3)]  # (B, T, D) windows
    late = torch.randn(4, 10, 4) * 100.0  # after the gathering steps: must not count
    norm = gathered([*batches, late], steps=3)
    seen = torch.cat(batches).reshape(-1, 4).double()
    mean, std = norm.statistics()
    assert int(norm.batches_seen) == 3 and not norm.gathering
    assert torch.allclose(mean.double(), seen.mean(0), atol=1e-5)
    assert torch.allclose(std.double(), seen.std(0, unbiased=False), atol=1e-5)
    out = norm(torch.cat(batches))
    assert torch.allclose(out.reshape(-1, 4).mean(0), torch.zeros(4), atol=1e-4)
    assert torch.allclose(out.reshape(-1, 4).std(0, unbiased=False), torch.ones(4), atol=1e-4)


def test_eval_mode_and_no_grad_do_not_gather():
    plan = torch.randn(8, 6) + 5.0
    norm = PlanStandardizer(6, steps=10)
    norm.eval()
    assert torch.equal(norm(plan), plan)  # nothing gathered yet: the plan passes unchanged
    norm.train()
    with torch.no_grad():
        norm(plan)
    assert int(norm.batches_seen) == 0 and float(norm.count) == 0
    norm(plan)
    assert int(norm.batches_seen) == 1 and float(norm.count) == 8
    norm.eval()
    norm(plan * 3)
    assert float(norm.count) == 8


def test_a_dimension_that_never_varied_is_floored_not_divided_by_zero():
    plan = torch.randn(64, 3)
    plan[:, 2] = 0.0  # a ReLU unit that was never active in training
    norm = gathered([plan], steps=1)
    _, std = norm.statistics()
    assert std[2] == pytest.approx(STD_FLOOR_FRACTION * std[:2].sum().item() / 3, rel=1e-5)
    fired = torch.tensor([[0.0, 0.0, 1.0]])
    assert torch.isfinite(norm(fired)).all() and norm(fired)[0, 2] == pytest.approx(1.0 / std[2].item(), rel=1e-5)


def test_statistics_survive_a_state_dict_round_trip():
    norm = gathered([torch.randn(16, 5) * 3 + 1], steps=1)
    copy = PlanStandardizer(5, steps=1)
    copy.load_state_dict(norm.state_dict())
    copy.eval()
    plan = torch.randn(4, 5)
    assert torch.equal(copy(plan), norm.eval()(plan)) and not copy.gathering


def test_needs_a_gathering_step():
    with pytest.raises(ValueError, match="at least one training batch"):
        PlanStandardizer(4, steps=0)


def test_a_bf16_plan_is_standardised_in_float32_and_keeps_its_dtype():
    torch.manual_seed(0)
    plan = torch.randn(32, 4) * 0.05 + 40.0  # large common offset, small spread: bf16 arithmetic would lose it
    norm = gathered([plan], steps=1)
    out = norm.eval()(plan.bfloat16())
    assert out.dtype == torch.bfloat16
    expected = norm(plan.bfloat16().float())
    # bf16 keeps 8 significant bits: the only error left is the output's own rounding (< 2**-8 relative).
    assert torch.allclose(out.float(), expected, rtol=2**-8, atol=1e-3)
    assert (out.float() - expected).abs().max() > 0  # the output really is bf16-rounded, not float32


def test_buffers_have_no_float64_so_the_policy_moves_to_mps():
    norm = gathered([torch.randn(16, 5)], steps=1)
    dtypes = {name: buffer.dtype for name, buffer in norm.named_buffers()}
    assert dtypes == {"batches_seen": torch.long, "count": torch.long, "mean": torch.float32, "m2": torch.float32}


def _gather_on_rank(rank: int, world: int, init_file: str, batches: list[torch.Tensor], results) -> None:
    torch.distributed.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world)
    try:
        norm = gathered([batches[rank]], steps=1)
        mean, std = norm.statistics()
        results.put((rank, int(norm.count), mean.tolist(), std.tolist()))  # plain lists: no shared memory
    finally:
        torch.distributed.destroy_process_group()


def test_under_torch_distributed_every_rank_gathers_the_moments_of_all_ranks(tmp_path):
    torch.manual_seed(0)
    # Two ranks with different batch sizes and very different data.
    batches = [torch.randn(6, 3, 4) * 2.0 + 5.0, torch.randn(2, 3, 4) * 0.5 - 3.0]
    context = torch.multiprocessing.get_context("spawn")
    results = context.Queue()
    processes = [
        context.Process(target=_gather_on_rank, args=(rank, 2, str(tmp_path / "init"), batches, results))
        for rank in range(2)
    ]
    for process in processes:
        process.start()
    gathered_by_rank = dict((r, rest) for r, *rest in (results.get(timeout=120) for _ in processes))
    for process in processes:
        process.join(timeout=60)
        assert process.exitcode == 0
    every = torch.cat([b.reshape(-1, 4) for b in batches]).double()
    for count, mean, std in gathered_by_rank.values():
        assert count == every.shape[0]
        assert torch.allclose(torch.tensor(mean, dtype=torch.float64), every.mean(0), atol=1e-5)
        assert torch.allclose(torch.tensor(std, dtype=torch.float64), every.std(0, unbiased=False), atol=1e-5)


def test_frozen_statistics_need_no_host_sync_per_call(monkeypatch):
    """After gathering, a forward pass must not read a buffer back to the host (a GPU stall)."""
    norm = gathered([torch.randn(4, 5, 3) for _ in range(2)], steps=2)
    norm(torch.randn(2, 3))  # the first call after the last gathering step reads the buffers once

    def no_sync(self, *args):
        raise AssertionError("forward read a tensor back to the host")

    for name in ("__int__", "__bool__", "__float__", "item"):
        monkeypatch.setattr(torch.Tensor, name, no_sync)
    for mode in (norm.train, norm.eval):
        mode()
        assert norm(torch.randn(2, 3)).shape == (2, 3)


def test_loading_a_state_dict_refreshes_what_the_host_knows():
    """A module that has already run (and mirrored 'no statistics yet, still gathering') must use
    statistics loaded into it afterwards (what --resume and from_pretrained do)."""
    trained = gathered([torch.randn(16, 4) * 3.0 + 7.0], steps=1)
    fresh = PlanStandardizer(4, steps=1)
    fresh.eval()
    plan = torch.randn(8, 4) * 3.0 + 7.0
    assert torch.equal(fresh(plan), plan)
    assert fresh.gathering
    fresh.load_state_dict(trained.state_dict())
    assert not fresh.gathering
    assert torch.allclose(fresh(plan), trained(plan))
    assert not torch.allclose(fresh(plan), plan)
