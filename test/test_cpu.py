"""``relformer_ros.cpu``: two CPUs of one model name are told apart by family, model and ISA."""

import pathlib

import pytest

from relformer_ros.cpu import Cpu, parse_cpuinfo, this_cpu
from relformer_ros.model.inference import cpu_bf16_flags

AVX2 = "fpu sse4_2 avx f16c fma avx2 sha_ni"
AVX512 = AVX2 + " avx512f avx512bw avx512vl avx512_vnni avx512_bf16 avx_vnni"


def cpuinfo(family: int, model: int, flags: str, processors: int = 2) -> str:
    """A /proc/cpuinfo of ``processors`` alike virtual CPUs named "AMD EPYC"."""
    block = (
        "processor\t: {i}\nvendor_id\t: AuthenticAMD\ncpu family\t: {family}\n"
        "model\t\t: {model}\nmodel name\t: AMD EPYC\nstepping\t: 0\nflags\t\t: {flags}\n\n"
    )
    return "".join(
        block.format(i=i, family=family, model=model, flags=flags) for i in range(processors)
    )


def test_same_model_name_told_apart() -> None:
    target, other = parse_cpuinfo(cpuinfo(23, 1, AVX2)), parse_cpuinfo(cpuinfo(26, 2, AVX512))
    assert target.model_name == other.model_name == "AMD EPYC"
    assert target.describe().startswith("AMD EPYC (family 23, model 1), 2 logical CPUs, AVX2 only")
    assert other.describe().startswith("AMD EPYC (family 26, model 2), 2 logical CPUs, AVX-512")
    assert "avx512f" not in target.describe()
    assert "avx512_bf16" in other.describe()
    assert target.has("avx512_bf16", "amx_bf16") == ()
    assert other.has("amx_bf16", "avx512_bf16") == ("avx512_bf16",)


@pytest.mark.parametrize(
    ("flags", "isa"),
    [
        (AVX512 + " amx_tile amx_bf16", "AVX-512 + AMX"),
        (AVX512, "AVX-512"),
        (AVX2, "AVX2 only"),
        ("fpu sse4_2 avx", "no AVX2"),
        ("", "ISA unknown"),
    ],
)
def test_isa_class(flags: str, isa: str) -> None:
    assert parse_cpuinfo(cpuinfo(25, 1, flags, processors=4)).isa == isa


def test_arm() -> None:
    """An Arm cpuinfo: ``Features`` for flags, no model name (the machine's name instead)."""
    text = "processor\t: 0\nFeatures\t: fp asimd evtstrm sve\nCPU part\t: 0xd40\n\n" * 2
    cpu = parse_cpuinfo(text)
    assert cpu.isa == "SVE" and cpu.logical_cpus == 2
    assert cpu.describe().endswith("2 logical CPUs, SVE: asimd sve")
    assert parse_cpuinfo(text.replace(" sve", "")).isa == "NEON"


def test_fields_missing() -> None:
    """An ARM or emulated cpuinfo (no family, model or flags line) still names something."""
    cpu = parse_cpuinfo("processor\t: 0\nBogoMIPS\t: 50.00\n")
    assert cpu.family == cpu.model == "" and cpu.logical_cpus == 1
    assert cpu.describe().endswith("1 logical CPUs, ISA unknown")
    assert "(" not in Cpu("X").describe()


@pytest.mark.skipif(not pathlib.Path("/proc/cpuinfo").is_file(), reason="Linux only")
def test_this_machine() -> None:
    """The description carries this machine's family/model line and its AVX-512 verdict;
    ``auto`` precision reads its bf16 flags from the same place."""
    text = pathlib.Path("/proc/cpuinfo").read_text()
    lines = {
        x.split(":")[0].strip(): x.split(":", 1)[1] for x in text.splitlines()[::-1] if ":" in x
    }
    if "cpu family" not in lines:
        pytest.skip("no cpu family in /proc/cpuinfo (not x86)")
    family, flags = lines["cpu family"].strip(), set(lines.get("flags", "").split())
    cpu = this_cpu()
    assert f"(family {family}, model " in cpu.describe()
    assert cpu.logical_cpus == text.count("\nprocessor") + text.startswith("processor")
    assert ("AVX-512" in cpu.describe()) == ("avx512f" in flags)
    assert set(cpu_bf16_flags()) == flags & {"avx512_bf16", "amx_bf16"}
