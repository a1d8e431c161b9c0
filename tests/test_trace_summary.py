"""benchmarks.trace_summary on a hand-written XSpace (two CUDA streams, a derived line) and on
a real CPU trace."""

import json

import pytest

from benchmarks import trace_summary as ts

# Stream 1: fusion [0, 4) µs, warp kernel [6, 8) µs; stream 2: memcpy [3, 5) µs, fusion
# [10, 11) µs. A derived "XLA Ops" line repeats the fusion (it must not be counted).
XSPACE = """
planes { id: 1 name: "/device:GPU:0"
  lines { id: 1 name: "Stream #13(Compute)" timestamp_ns: 1000
    events { metadata_id: 1 offset_ps: 0 duration_ps: 4000000 }
    events { metadata_id: 2 offset_ps: 6000000 duration_ps: 2000000 }
  }
  lines { id: 2 name: "Stream #14(MemcpyD2D)" timestamp_ns: 1000
    events { metadata_id: 3 offset_ps: 3000000 duration_ps: 2000000 }
    events { metadata_id: 1 offset_ps: 10000000 duration_ps: 1000000 }
  }
  lines { id: 3 name: "XLA Ops" timestamp_ns: 1000
    events { metadata_id: 1 offset_ps: 0 duration_ps: 4000000 }
  }
  event_metadata { key: 1 value { id: 1 name: "loop_broadcast_fusion" } }
  event_metadata { key: 2 value { id: 2 name: "solve_ab12_cuda_kernel_forward" } }
  event_metadata { key: 3 value { id: 3 name: "MemcpyD2D" } }
}
planes { id: 2 name: "/host:CPU"
  lines { id: 1 name: "python" timestamp_ns: 0
    events { metadata_id: 1 offset_ps: 0 duration_ps: 50000000 }
  }
  event_metadata { key: 1 value { id: 1 name: "env step (warp) N=20" } }
}
"""


def _data():
    from jax.profiler import ProfileData

    return ProfileData.from_serialized_xspace(ProfileData.text_proto_to_serialized_xspace(XSPACE))


def test_summary_counts_stream_events_their_union_and_categories():
    s = ts.summarize_data(_data(), per=2, top=2)
    assert s["label"] == "env step (warp) N=20"
    d = s["devices"]["/device:GPU:0"]
    assert d["kernels"] == 2.0  # 4 stream events, per 2 steps; the derived line left out
    assert d["kernel_ms"] == pytest.approx((4 + 2 + 2 + 1) / 2 / 1e3)
    assert d["busy_ms"] == pytest.approx((5 + 2 + 1) / 2 / 1e3)  # [0,5) ∪ [6,8) ∪ [10,11)
    assert d["span_ms"] == pytest.approx(11 / 2 / 1e3)
    assert d["idle_pct"] == pytest.approx(100 * 3 / 11)
    cats = d["categories"]
    assert cats["xla"] == {"count": 1.0, "ms": pytest.approx(5 / 2 / 1e3), "mean_us": 2.5}
    assert cats["warp"]["count"] == 0.5 and cats["warp"]["mean_us"] == 2.0
    assert cats["memory"]["count"] == 0.5
    assert [t["name"] for t in d["top"]] == ["loop_broadcast_fusion", "MemcpyD2D"]


def test_categories_and_bad_input():
    assert ts.category("fwd_velocity_3f2a_cuda_kernel_forward") == "warp"
    assert ts.category("Memset (Device)") == "memory"
    assert ts.category("input_reduce_fusion_2") == "xla"
    assert ts.summarize_events([])["kernels"] == 0
    with pytest.raises(ValueError, match="per must be"):
        ts.summarize_events([("a", 0.0, 1.0)], per=0)


def test_dir_of_a_real_cpu_trace_and_the_command_line(tmp_path, capsys):
    import jax
    import jax.numpy as jnp

    with pytest.raises(FileNotFoundError, match="no \\*.xplane.pb"):
        ts.summarize_dir(tmp_path)
    f = jax.jit(lambda x: jnp.sin(x) @ x)
    x = jnp.ones((8, 8))
    f(x).block_until_ready()
    with jax.profiler.trace(str(tmp_path / "tr")), jax.profiler.TraceAnnotation("f N=8"):
        f(x).block_until_ready()
    out = tmp_path / "s.json"
    got = ts.main([str(tmp_path / "tr"), "--json", str(out)])
    assert len(got) == 1 and got[0]["label"] == "f N=8" and got[0]["devices"] == {}
    assert json.loads(out.read_text())[0]["file"].endswith(".xplane.pb")
    assert "no accelerator plane" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        ts.main([str(tmp_path / "missing")])
