"""`benchmarks/profile_update.py`, whose split of an update docs/performance.md quotes: ops land in
the right group, under both the profiler's and FlopCounterMode's names, and the FLOPs are the
hand count."""
import pytest
import torch

from benchmarks.profile_update import GROUPS, gflop_by_group, group_of, profile


def test_ops_are_grouped_under_both_naming_schemes():
    assert group_of("aten::convolution_backward") == group_of("aten.convolution") == "convolution"
    assert group_of("aten::mkldnn_convolution") == "convolution"
    assert group_of("aten::addmm") == group_of("aten.mm") == group_of("aten.bmm") == "matmul"
    assert group_of("aten::copy_") == "copy"
    assert group_of("aten::elu") == group_of("autograd::engine::evaluate_function: MmBackward0") == "other"


def tiny_net():
    torch.manual_seed(0)
    conv, linear = torch.nn.Conv2d(3, 8, 4, stride=2), torch.nn.Linear(8 * 7 * 7, 5)
    x = torch.rand(2, 3, 16, 16)
    return lambda: linear(conv(x).flatten(1))


def test_flops_of_a_conv_and_a_linear_are_the_hand_count():
    gflop = gflop_by_group(tiny_net())
    # conv: 2 · (2·8·7·7 outputs) · (3·4·4 weights each); linear: 2 · 2 rows · 392 · 5
    assert gflop["convolution"] * 1e9 == pytest.approx(2 * (2 * 8 * 7 * 7) * (3 * 4 * 4))
    assert gflop["matmul"] * 1e9 == pytest.approx(2 * 2 * 392 * 5)
    assert gflop["copy"] == gflop["other"] == 0


def test_the_profile_times_each_group_of_a_real_step():
    result = profile(tiny_net(), warmup=1)
    assert set(result["seconds"]) == set(GROUPS) == set(result["gflop"])
    assert result["seconds"]["convolution"] > 0 and result["seconds"]["matmul"] > 0
    assert 0 < sum(result["seconds"].values()) <= result["update_s"] * 1.5
    assert result["top"] and all(count > 0 for _, _, count in result["top"])
