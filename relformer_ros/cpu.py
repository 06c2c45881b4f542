"""The CPU this process runs on, told apart from its siblings: name, family/model and ISA class.

Two virtual CPUs can share a model name ("AMD EPYC") and differ in everything that sets this
package's speed: one with AVX-512 and native bf16, one with AVX2 only. The benchmarks print
``this_cpu().describe()`` with every table, the node logs it at start-up, and the inference
precision ``auto`` reads the bf16 flags from here. Linux's ``/proc/cpuinfo``; elsewhere the
platform's processor string and no flags.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import pathlib
import platform

CPUINFO = pathlib.Path("/proc/cpuinfo")
# the flags that decide which kernels run, in the order they are printed
SIMD_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "f16c",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "amx_bf16",
    "amx_int8",
    "amx_tile",
    "asimd",  # Arm: NEON
    "sve",
)


@dataclasses.dataclass(frozen=True)
class Cpu:
    """What ``/proc/cpuinfo`` says of the first processor (the others are alike on a VM)."""

    model_name: str
    vendor: str = ""
    family: str = ""
    model: str = ""
    logical_cpus: int = 0
    flags: frozenset[str] = frozenset()

    def has(self, *flags: str) -> tuple[str, ...]:
        """Which of ``flags`` this CPU advertises, in the order asked."""
        return tuple(f for f in flags if f in self.flags)

    @property
    def isa(self) -> str:
        """The vector ISA class: ``AVX-512 + AMX``, ``AVX-512``, ``AVX2 only``, ``no AVX2``;
        on Arm ``SVE`` or ``NEON``."""
        if not self.flags:
            return "ISA unknown"
        if "avx512f" in self.flags:
            return "AVX-512 + AMX" if "amx_tile" in self.flags else "AVX-512"
        if "avx2" in self.flags:
            return "AVX2 only"
        if "asimd" in self.flags:
            return "SVE" if "sve" in self.flags else "NEON"
        return "no AVX2"

    def describe(self) -> str:
        """One line naming this CPU apart from others of the same model name, e.g.
        ``AMD EPYC (family 23, model 1), 2 logical CPUs, AVX2 only: sse4_2 avx avx2 fma f16c``."""
        ident = ", ".join(
            f"{k} {v}" for k, v in (("family", self.family), ("model", self.model)) if v
        )
        name = f"{self.model_name} ({ident})" if ident else self.model_name
        count = f", {self.logical_cpus} logical CPUs" if self.logical_cpus else ""
        simd = " ".join(self.has(*SIMD_FLAGS))
        return f"{name}{count}, {self.isa}" + (f": {simd}" if simd else "")


def parse_cpuinfo(text: str) -> Cpu:
    """A ``Cpu`` from the text of ``/proc/cpuinfo`` (the first processor's fields)."""
    fields: dict[str, str] = {}
    processors = 0
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if not sep:
            continue
        key = key.strip()
        if key == "processor":
            processors += 1
        fields.setdefault(key, value.strip())
    return Cpu(
        model_name=fields.get("model name")
        or platform.processor()
        or platform.machine()
        or "unknown CPU",
        vendor=fields.get("vendor_id", ""),
        family=fields.get("cpu family", ""),
        model=fields.get("model", ""),
        logical_cpus=processors,
        flags=frozenset((fields.get("flags") or fields.get("Features", "")).split()),  # x86, Arm
    )


@functools.cache
def this_cpu() -> Cpu:
    """This machine's CPU (read once)."""
    try:
        cpu = parse_cpuinfo(CPUINFO.read_text())
    except OSError:
        cpu = Cpu(platform.processor() or platform.machine() or "unknown CPU")
    return cpu if cpu.logical_cpus else dataclasses.replace(cpu, logical_cpus=os.cpu_count() or 0)
