"""``benchmarks.profile_bench`` reads a profile: per-op sums over a hand-written XSpace (a GPU
plane with a CUDA stream and a derived line that repeats its ops, and a host plane), checked
against the durations written into it."""

import pytest
from jax.profiler import ProfileData

from benchmarks import profile_bench

STATS = """
  stat_metadata { key: 10 value { id: 10 name: "hlo_op" } }
  stat_metadata { key: 11 value { id: 11 name: "hlo_module" } }
"""


def _event(metadata_id, offset_us, duration_us, op, module="jit_step"):
    return (f"events {{ metadata_id: {metadata_id} offset_ps: {int(offset_us * 1e6)} "
            f"duration_ps: {int(duration_us * 1e6)} stats {{ metadata_id: 10 str_value: \"{op}\" }} "
            f"stats {{ metadata_id: 11 str_value: \"{module}\" }} }}")


def _xspace(device_events, derived_events=(), host_events=()):
    kernels = """
  event_metadata { key: 1 value { id: 1 name: "sm90_xmma_fprop_implicit_gemm" } }
  event_metadata { key: 2 value { id: 2 name: "loop_add_fusion" } }
  event_metadata { key: 3 value { id: 3 name: "sm90_xmma_gemm_bf16" } }
"""
    device = (f'planes {{ id: 1 name: "/device:GPU:0" '
              f'lines {{ id: 1 name: "Stream #13(Compute)" timestamp_ns: 0 {" ".join(device_events)} }} '
              f'lines {{ id: 2 name: "XLA Ops" timestamp_ns: 0 {" ".join(derived_events)} }} '
              f'{kernels} {STATS} }}')
    host = (f'planes {{ id: 2 name: "/host:CPU" '
            f'lines {{ id: 1 name: "python" timestamp_ns: 0 {" ".join(host_events)} }} {kernels} {STATS} }}')
    return ProfileData.from_text_proto(device + "\n" + host)


def test_ops_are_summed_over_the_streams_only_and_sorted():
    device = [_event(1, 0, 30, "convolution.4"), _event(2, 40, 5, "fusion.1"),
              _event(1, 50, 20, "convolution.4"), _event(3, 80, 12, "custom-call.2")]
    derived = [_event(2, 0, 500, "fusion.1")]  # a derived view of the same ops: not counted
    host = [_event(2, 0, 900, "fusion.9")]  # host work, ignored while the device has ops
    rows = profile_bench.op_times(_xspace(device, derived, host))
    assert [(r["op"], r["total_ns"], r["count"]) for r in rows] == [
        ("convolution.4", 50_000.0, 2), ("custom-call.2", 12_000.0, 1), ("fusion.1", 5_000.0, 1)]
    assert [r["category"] for r in rows] == ["convolution", "matmul", "elementwise fusion"]
    assert rows[0]["kernels"] == ["sm90_xmma_fprop_implicit_gemm"] and rows[0]["module"] == "jit_step"


def test_without_device_ops_the_host_ops_are_counted():
    host = [_event(2, 0, 7, "fusion.9"), _event(2, 10, 3, "fusion.9")]
    rows = profile_bench.op_times(_xspace([], host_events=host))
    assert [(r["op"], r["total_ns"], r["count"]) for r in rows] == [("fusion.9", 10_000.0, 2)]


def test_the_summary_is_per_call_with_shares_that_add_up():
    device = [_event(1, 0, 30, "convolution.4"), _event(2, 40, 10, "fusion.1"),
              _event(1, 50, 30, "convolution.4"), _event(2, 90, 10, "fusion.1")]
    summary = profile_bench.summarise(profile_bench.op_times(_xspace(device)), calls=2, wall_ms=0.1, top=1)
    assert summary["device_ms_per_call"] == pytest.approx(0.04)  # 80 us over 2 calls
    assert summary["ops_per_call"] == 2
    assert summary["categories"]["convolution"] == {"ms_per_call": pytest.approx(0.03),
                                                    "share": pytest.approx(0.75)}
    assert summary["categories"]["elementwise fusion"]["share"] == pytest.approx(0.25)
    (top,) = summary["top_ops"]
    assert (top["op"], top["launches_per_call"], top["share"]) == ("convolution.4", 1, pytest.approx(0.75))


@pytest.mark.parametrize("op, kernel, expected", [
    ("cudnn-conv.3", "sm90_xmma_fprop_implicit_gemm", "convolution"),
    ("wrapped_convert.50", "wrapped_convert.50", "other"),  # "conv" inside "convert" is no convolution
    ("transpose_copy_fusion.1", "transpose_copy_fusion.1", "copy / transpose"),
    ("reduce_bitcast_fusion.16", "reduce_bitcast_fusion.16", "reduction"),
    ("custom-call.2", "sm90_xmma_gemm_bf16", "matmul"),
])
def test_the_categories_follow_the_first_matching_name_fragment(op, kernel, expected):
    assert profile_bench.category(op, [kernel]) == expected
