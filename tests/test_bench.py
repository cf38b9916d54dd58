import jax
import jax.numpy as jnp
import pytest

from bosa import bench


def test_matmul_flops_counts_the_branch_taken_and_every_scan_step():
    a, b = jnp.ones((4, 8)), jnp.ones((8, 16))

    def f(x, pick):
        y = jax.lax.cond(pick, lambda v: v @ b @ b.T, lambda v: v @ b[:, :2] @ b[:, :2].T, x @ a)
        return jax.lax.scan(lambda c, _: (c @ b @ b.T, None), y, length=3)[0]

    x = jnp.ones((2, 4))
    body = 2 * (2 * 2 * 8 * 16)  # (2,8)@(8,16) then (2,16)@(16,8)
    for pick, branch in ((True, 2 * (2 * 2 * 8 * 16)), (False, 2 * (2 * 2 * 8 * 2))):
        flops, out = bench.matmul_flops(f, x, pick)
        assert flops == 2 * 2 * 4 * 8 + branch + 3 * body
        assert jnp.allclose(out, f(x, pick))


@pytest.mark.slow
def test_bench_run_reports_throughput_and_the_machine():
    result = bench.run(["bc"], chunk=2, seconds=0.05, rows=512, batch_size=32)
    r = result["results"]["bc"]
    assert set(result["results"]) == {"bc"} and r["updates_per_s"] > 0 and r["matmul_flops_per_update"] > 0
    assert 0 < r["fraction_of_peak_256"] and r["peak_1024"] > 0
    assert result["machine"]["jax"] == jax.__version__ and result["batch_size"] == 32


@pytest.mark.slow
def test_bench_phases_times_each_pre_training_phase_under_its_rates_key():
    result = bench.run(["mabe"], chunk=2, seconds=0.05, rows=512, batch_size=32, phases=True)["results"]
    assert set(result) == {"mabe", "mabe/dynamics/hidden=200x200x200x200/members=7", "mabe/prior/hidden=256x256"}
    assert all(r["updates_per_s"] > 0 for r in result.values())
