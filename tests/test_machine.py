"""armnet_rl.lab.machine: what a benchmark's JSON and a results table say of their machine."""
from armnet_rl.lab.machine import cpu_name, matmul_gflops

# /proc/cpuinfo of two machines that both call themselves "AMD EPYC" (a first-generation core,
# family 23 model 1, and a later one, family 25), and of an Intel one. ZEN1 has a second block that
# differs, so that only the first processor's is read.
ZEN1 = "processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 23\nmodel\t\t: 1\nmodel name\t: AMD EPYC\n\n" \
       "processor\t: 1\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\nmodel\t\t: 17\nmodel name\t: AMD EPYC\n"
ZEN4 = "processor\t: 0\ncpu family\t: 25\nmodel\t\t: 17\nmodel name\t: AMD EPYC\n"
XEON = "processor\t: 0\ncpu family\t: 6\nmodel\t\t: 85\nmodel name\t: Intel(R) Xeon(R) Processor @ 2.00GHz\n"


def test_the_cpu_name_tells_apart_generations_that_share_a_model_name():
    assert cpu_name(ZEN1) == "AMD EPYC (family 23, model 1)"  # the first processor's block, not the last one's
    assert cpu_name(ZEN4) == "AMD EPYC (family 25, model 17)"
    assert cpu_name(XEON) == "Intel(R) Xeon(R) Processor @ 2.00GHz (family 6, model 85)"
    assert cpu_name("processor\t: 0\nmodel name\t: ARMv8\n") == "ARMv8"  # no family numbers: the name alone


def test_the_matmul_rate_is_measured_on_one_thread_and_leaves_the_thread_count_as_it_was():
    import torch

    before = torch.get_num_threads()
    rate = matmul_gflops(size=128, repeats=3)
    assert rate > 0.1 and torch.get_num_threads() == before
