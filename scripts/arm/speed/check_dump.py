"""Check insnmix's encoding decoder against a disassembler: each line of a dump (the plugin's dump=PATH option:
instruction word, class, qemu's disassembly, once per distinct word) must have a class that its mnemonic and
operands allow. qemu 7.2's capstone prints `.byte` for words it does not know (fp16 arithmetic, LSE atomics);
those are disassembled again by GNU binutils (aarch64-linux-gnu-objdump, Debian's binutils-aarch64-linux-gnu).
A word neither knows is a disagreement. Prints the disagreements; exit 1 when there is any.

Usage: python check_dump.py DUMP [DUMP...]
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from typing import Dict, Iterable, List, Set, Tuple

DOT = {"sdot", "udot", "usdot", "sudot"}
MMLA = {"smmla", "ummla", "usmmla"}
BF16 = {"bfdot", "bfmmla", "bfmlalb", "bfmlalt", "bfcvt", "bfcvtn", "bfcvtn2"}
FP16_WIDENING = {"fmlal", "fmlal2", "fmlsl", "fmlsl2"}
CONVERT = {"fcvtl", "fcvtl2", "fcvtn", "fcvtn2"}
FP_LIKE = re.compile(r"^(f[a-z0-9]+|[su]cvtf)$")
LDST = re.compile(r"^(ld|st|prfm|prfum|cas|swp)")
FP_REG = re.compile(r"^[qdshb]\d+$")
SVE_REG = re.compile(r"^[zp]\d+(\.[bhsdq]|/[zm]|$)")
OBJDUMP = "aarch64-linux-gnu-objdump"


def expected(disas: str) -> Set[str]:
    mnemonic, _, operands = disas.strip().partition(" ")
    mnemonic = mnemonic.lower()
    ops = [o.strip() for o in operands.replace("{", "").replace("}", "").split(",")]
    first = ops[0] if ops else ""
    vector = any(re.match(r"^v\d+\.", o) for o in ops)
    if mnemonic in (".byte", ".inst", "udf"):  # no disassembler knows the word: no class can be checked
        return set()
    if any(SVE_REG.match(o) for o in ops):
        return {"sve", "other"}
    if LDST.match(mnemonic):
        return {"simd_ldst"} if (FP_REG.match(first) or first.startswith("v")) else {"ldst"}
    if mnemonic in DOT:
        return {"int8_dot"}
    if mnemonic in MMLA:
        return {"int8_mmla"}
    if mnemonic in BF16:
        return {"bf16"}
    if mnemonic in FP16_WIDENING:
        return {"fp16_simd"}
    if mnemonic in CONVERT:
        half = any(o.endswith((".4h", ".8h")) for o in ops)
        return {"fp16_convert"} if half else {"simd_other"}
    if mnemonic == "fmov":
        return {"simd_other", "fp_scalar"}  # vector immediate / register moves
    if FP_LIKE.match(mnemonic) and mnemonic not in ("fjcvtzs",):
        lanes = " ".join(ops)
        if vector or "[" in lanes:
            if re.search(r"\.(4s|2s)\b|\.s\[", lanes):
                return {"fp32_simd"}
            if re.search(r"\.(8h|4h)\b|\.h\[", lanes):
                return {"fp16_simd"}
            return {"simd_other"}  # .2d: double precision
        # scalar registers: the scalar FP group or an AdvSIMD scalar instruction (fabd, fmulx, frecps, fcm*)
        if all(FP_REG.match(o) or o.startswith("#") or o in ("", "#0.0") or re.match(r"^[wx]\d+|^[wx]zr", o)
               for o in ops):  # fmt: skip
            return {"fp_scalar", "fp32_simd", "fp16_simd", "simd_other"}
        return {"fp_scalar", "fp32_simd", "fp16_simd", "simd_other"}
    if vector or FP_REG.match(first) or (ops and any(FP_REG.match(o) for o in ops[:2])):
        return {"simd_other", "fp_scalar"}
    return {"other"}


def gnu_disassembly(words: List[str]) -> Dict[str, str]:
    """word (8 hex digits) -> GNU objdump's disassembly, for the words given."""
    if not words or shutil.which(OBJDUMP) is None:
        return {}
    with tempfile.NamedTemporaryFile(suffix=".bin") as raw:
        raw.write(b"".join(int(w, 16).to_bytes(4, "little") for w in words))
        raw.flush()
        listing = subprocess.run([OBJDUMP, "-D", "-b", "binary", "-maarch64", raw.name], capture_output=True,
                                 text=True, check=True).stdout  # fmt: skip
    found = {}
    for line in listing.splitlines():
        fields = line.strip().split("\t")
        if len(fields) >= 3 and fields[0].endswith(":"):
            found[fields[1].strip()] = " ".join(f.strip() for f in fields[2:]).split("//")[0].strip()
    return found


def check(lines: Iterable[str]) -> Tuple[Counter, List[str]]:
    by_class: Counter = Counter()
    bad: List[str] = []
    rows = [parts for parts in (line.rstrip("\n").split("\t") for line in lines) if len(parts) == 3]
    unknown = [word for word, _, disas in rows if disas.startswith(".byte")]
    again = gnu_disassembly(unknown)
    for word, cls, disas in rows:
        disas = again.get(word, disas)
        by_class[cls] += 1
        allowed = expected(disas)
        if cls not in allowed:
            wanted = " or ".join(sorted(allowed)) or "a word some disassembler knows"
            bad.append(f"{word} {cls:13s} {disas}   (expected {wanted})")
    return by_class, bad


def main() -> None:
    total: Counter = Counter()
    bad_all: List[str] = []
    for path in sys.argv[1:]:
        with open(path, errors="replace") as f:
            by_class, bad = check(f)
        total.update(by_class)
        bad_all += bad
    print("distinct instruction words per class: " + ", ".join(f"{k} {v}" for k, v in total.most_common()))
    for line in bad_all[:200]:
        print("MISMATCH", line)
    print(f"{len(bad_all)} of {sum(total.values())} distinct words disagree with the disassembly")
    sys.exit(1 if bad_all else 0)


if __name__ == "__main__":
    main()
