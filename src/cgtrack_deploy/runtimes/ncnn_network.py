"""ncnn (CPU) runtime: a model folder written by `cgtrack-export --format ncnn` (cgtrack_deploy.ncnn_file).

Optional: `pip install 'cgtrack-deploy[ncnn]'`. The folder's parts are checked against its cgtrack.json before
ncnn reads them. `arithmetic` is the fp16 policy (cgtrack_deploy.arithmetic): "auto" computes in fp16 storage and
arithmetic only on a CPU that has fp16 arithmetic (ARMv8.2 `asimdhp`: Cortex-A55/A76/A78, not A72 or x86) and only
when the file carries a passed ncnn fp16 gate; "fp16" asks for it ungated, "fp32" never. ncnn's own defaults turn
fp16 on wherever the CPU has it, so every option is set here explicitly.

describe() reports what ncnn used, read off the blobs it computed: their element size (2 bytes: fp16 storage) and
their packing (elements per SIMD lane group).
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np

from ..arithmetic import Choice, check_policy, choose
from ..config import INPUT_NAMES
from ..errors import ModelFileError, RuntimeUnavailableError
from ..ncnn_file import read_folder
from .base import check_threads

try:
    import ncnn
except ImportError as e:  # the registry turns this into "install cgtrack-deploy[ncnn]"
    raise RuntimeUnavailableError("the ncnn runtime is not installed: pip install 'cgtrack-deploy[ncnn]'") from e

POLICIES = ("auto", "fp32", "fp16")


def cpu_has_fp16_arithmetic() -> bool:
    return bool(ncnn.cpu_support_arm_asimdhp())


def reduced_arithmetic() -> Optional[str]:
    """What ncnn would compute an fp32 model in on this CPU by its own defaults: fp16 where it has the arithmetic."""
    return "fp16" if cpu_has_fp16_arithmetic() else None


class NcnnNetwork:
    runtime = "ncnn"

    def __init__(self, path, threads: int = 2, arithmetic: str = "auto"):
        folder = read_folder(path)
        self.source, self.contract = folder.path, folder.contract
        self.threads = check_threads(threads)
        self.policy = check_policy(arithmetic, self.runtime, POLICIES)
        self.choice = choose(arithmetic, self.runtime, self.contract, reduced_arithmetic())
        self.arithmetic = self.choice.arithmetic
        self.net = ncnn.Net()
        opt = self.net.opt
        opt.num_threads = self.threads
        fp16 = self.arithmetic == "fp16"
        opt.use_fp16_storage = opt.use_fp16_packed = opt.use_fp16_arithmetic = fp16
        opt.use_bf16_storage = False
        opt.use_packing_layout = True
        if self.net.load_param(folder.param) != 0:
            raise ModelFileError(f"{folder.param}: ncnn cannot load this graph")
        if self.net.load_model(folder.bin) != 0:
            raise ModelFileError(f"{folder.bin}: ncnn cannot load these weights for {folder.param}")
        self._inputs = [self.contract.input_names[role] for role in INPUT_NAMES]
        self._outputs = [self.contract.output_names[role] for role in self.contract.output_order]
        # the first blob a layer computes (not an input, a constant or a copy), to read ncnn's packing off
        self._probe_blob = folder.graph.first_computed()
        self._used = self._probe_call()
        if self.arithmetic == "fp16" and not self._used["fp16_storage"]:
            self.choice = Choice("fp32", f"{self.choice.reason}; but ncnn kept its activations in fp32")
            self.arithmetic = "fp32"

    def _extractor(self, template: np.ndarray, search: np.ndarray):
        ex = self.net.create_extractor()
        for name, array in zip(self._inputs, (template, search)):
            ex.input(name, ncnn.Mat(np.ascontiguousarray(array[0], dtype=np.float32)))
        return ex

    def _probe_call(self) -> Dict[str, Any]:
        """Calls on zero crops: the output shapes against the contract (the param file has none), and how ncnn
        stored the blobs it computed (the first one, and the outputs before their conversion to fp32)."""
        shapes = [self.contract.inputs[role]["shape"] for role in INPUT_NAMES]
        ex = self._extractor(*(np.zeros(shape, np.float32) for shape in shapes))
        found = {}
        for name in self._outputs:
            status, mat = ex.extract(name)
            if status != 0:
                raise ModelFileError(f"{self.source}: ncnn cannot compute output {name!r} (status {status})")
            found[name] = [1, *np.array(mat).shape]
        self.contract.check_graph(
            {name: self.contract.inputs[role]["shape"] for role, name in zip(INPUT_NAMES, self._inputs)},
            found,
            source=self.source,
        )
        # type 1: each blob as stored, packing and element type kept; a fresh extractor, as lightmode has freed
        # the blobs the outputs no longer need
        fresh = self._extractor(*(np.zeros(shape, np.float32) for shape in shapes))
        stored = {}
        for name in [self._probe_blob, *self._outputs]:
            status, packed = fresh.extract(name, 1)
            if status != 0:
                raise ModelFileError(f"{self.source}: ncnn cannot compute blob {name!r} (status {status})")
            stored[name] = packed
        fp16 = [name for name, mat in stored.items() if mat.elemsize // max(1, mat.elempack) == 2]
        return {"fp16_storage": bool(fp16), "elempack": int(stored[self._probe_blob].elempack)}

    def __call__(self, template: np.ndarray, search: np.ndarray) -> Dict[str, np.ndarray]:
        ex = self._extractor(template, search)
        outputs = []
        for name in self._outputs:
            status, mat = ex.extract(name)
            if status != 0:
                raise ModelFileError(f"{self.source}: ncnn failed computing {name!r} (status {status})")
            outputs.append(np.array(mat, dtype=np.float32)[None])
        return self.contract.outputs_by_role(outputs)

    def describe(self) -> Dict[str, Any]:
        return {
            "runtime": self.runtime,
            "version": ncnn.__version__,
            "file": self.source,
            "threads": self.threads,
            "precision": self.contract.precision,
            "arithmetic": self.arithmetic,
            "arithmetic_policy": self.policy,
            "arithmetic_reason": self.choice.reason,
            "fp16_storage": self._used["fp16_storage"],
            "fp16_arithmetic": self._used["fp16_storage"] and self.arithmetic == "fp16",
            "packing": {"enabled": bool(self.net.opt.use_packing_layout), "elempack": self._used["elempack"]},
        }

    def __repr__(self) -> str:
        return f"NcnnNetwork({self.source!r}, threads={self.threads}, arithmetic={self.policy!r})"
