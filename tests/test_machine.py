"""armnet_rl.lab.machine: what a benchmark's JSON and a results table say of their machine."""
import torch

from armnet_rl.lab import machine
from armnet_rl.lab.machine import cpu_name, matmul_gflops

# /proc/cpuinfo of two machines that both call themselves "AMD EPYC" (a first-generation core,
# family 23 model 1, and a later one, family 25), and of an Intel one.
ZEN1 = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n\n" \
       "processor\t: 1\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n"
ZEN4 = "processor\t: 0\ncpu family\t: 25\nmodel\t\t: 17\nmodel name\t: AMD EPYC\n"
XEON = "processor\t: 0\ncpu family\t: 6\nmodel\t\t: 85\nmodel name\t: Intel(R) Xeon(R) Processor @ 2.00GHz\n"


def test_the_cpu_name_tells_apart_generations_that_share_a_model_name(tmp_path):
    for text, name in ((ZEN1, "AMD EPYC (family 23, model 1)"), (ZEN4, "AMD EPYC (family 25, model 17)"),
                       (XEON, "Intel(R) Xeon(R) Processor @ 2.00GHz (family 6, model 85)"),
                       ("processor\t: 0\nmodel name\t: ARMv8\n", "ARMv8")):  # no family numbers: the name alone
        (tmp_path / "cpuinfo").write_text(text)
        assert cpu_name(tmp_path / "cpuinfo") == name
    # Only the first processor's block: a later block's numbers are not taken for missing ones.
    (tmp_path / "cpuinfo").write_text("processor\t: 0\nmodel name\t: AMD EPYC\n\nprocessor\t: 1\ncpu family\t: 25\nmodel\t\t: 17\n")
    assert cpu_name(tmp_path / "cpuinfo") == "AMD EPYC"
    # No such file (not Linux): platform's name, never an error.
    assert cpu_name(tmp_path / "missing") and "family" not in cpu_name(tmp_path / "missing")


def test_the_matmul_rate_is_measured_on_one_thread_and_leaves_the_thread_count_as_it_was(monkeypatch):
    before = torch.get_num_threads()
    calls = []
    real = torch.set_num_threads
    monkeypatch.setattr(machine.torch, "set_num_threads", lambda n: (calls.append(n), real(n)))
    rate = matmul_gflops(size=128, repeats=3)
    assert rate > 0.1 and calls == [1, before] and torch.get_num_threads() == before
