"""Run one network inside the arm64 rootfs under the counting qemu (scripts/arm/speed/run.sh), with the insnmix
plugin's markers around every call, and write what ran (versions, settings, the precision the runtime chose) as
JSON. The counts themselves are in the plugin's marks file; scripts/arm/speed/marks.py turns them into
instructions per call.

Markers (the label of each): 1 after the imports, 2 after the model is loaded and ready, 1000+i before call i
(i = 0..calls), 1000+calls+1 after the last call. Call 0 is the first call (lazy initialisation, first-touch
allocation); the warm count is taken from calls 1..calls.

Two kinds of network:
  --cgtrack PATH   a CGTrack file through the project's own runtime layer (cgtrack_deploy.runtimes.open_network),
                   fed random template and search crops of the sizes its contract states
  --onnx PATH      a calibration model (no contract) under onnxruntime or OpenVINO, driven directly
  --ncnn PARAM     a calibration model under ncnn, with the options of ncnn's own benchmark (benchncnn) or fp32

Usage: python count.py --name NAME --out /check/out/NAME.json --runtime RUNTIME (--cgtrack P | --onnx P | --ncnn P)
       [--shape 1,3,224,224] [--arithmetic fp32|fp16|native] [--ov-precision default|f32|f16]
       [--ncnn-options bench|fp32] [--threads 1] [--calls 2]
"""

import argparse
import ctypes
import json
import os
import platform
import sys
import time

MARK_SYSCALL = 50805  # insnmix.c's default mark=N
# what a count means (markers, calls, inputs); part of every cached count's key (scripts/arm/speed/speed.py), so a
# change here that changes the counts must bump it
PROTOCOL = 2  # 2: ncnn's input array kept alive through every call (an ncnn.Mat does not own its array)
_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long


def mark(label: int) -> None:
    """The plugin writes its running totals at this system call; outside the plugin it fails with ENOSYS."""
    _libc.syscall(ctypes.c_long(MARK_SYSCALL), ctypes.c_long(label))


def cgtrack_network(args, info):
    import numpy as np

    from cgtrack_deploy.runtimes import open_network

    options = {}
    if args.runtime in ("ncnn", "openvino") and args.arithmetic:
        options["arithmetic"] = args.arithmetic
    net = open_network(args.cgtrack, runtime=args.runtime, threads=args.threads, **options)
    contract = net.contract
    rng = np.random.default_rng(0)
    template = rng.standard_normal((1, 3, contract.template_size, contract.template_size)).astype(np.float32)
    search = rng.standard_normal((1, 3, contract.search_size, contract.search_size)).astype(np.float32)
    described = net.describe()
    info.update(
        variant=contract.variant,
        precision=contract.precision,
        inputs={"template": list(template.shape), "search": list(search.shape)},
        described={k: v for k, v in described.items() if isinstance(v, (str, int, float, bool, type(None), dict))},
    )
    return lambda: net(template, search)


def onnx_network(args, info):
    import numpy as np

    shape = [int(v) for v in args.shape.split(",")]
    x = np.full(shape, 0.01, dtype=np.float32)
    info["inputs"] = {"input": shape}
    if args.runtime == "onnxruntime":
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = args.threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        session = ort.InferenceSession(args.onnx, options, providers=["CPUExecutionProvider"])
        name = session.get_inputs()[0].name
        info.update(runtime_version=ort.__version__, providers=session.get_providers())
        return lambda: session.run(None, {name: x})
    if args.runtime == "openvino":
        import openvino as ov

        core = ov.Core()
        config = {"INFERENCE_NUM_THREADS": args.threads, "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        if args.ov_precision != "default":
            config["INFERENCE_PRECISION_HINT"] = args.ov_precision
        compiled = core.compile_model(core.read_model(args.onnx), "CPU", config)
        request = compiled.create_infer_request()
        info.update(
            runtime_version=ov.__version__,
            ov_config={k: str(v) for k, v in config.items()},
            compiled_precision=str(compiled.get_property("INFERENCE_PRECISION_HINT")),
        )
        return lambda: request.infer({0: x})
    raise SystemExit(f"count.py: --onnx runs under onnxruntime or openvino, not {args.runtime}")


def ncnn_network(args, info):
    import ncnn
    import numpy as np

    shape = [int(v) for v in args.shape.split(",")]
    net = ncnn.Net()
    opt = net.opt
    opt.num_threads = args.threads
    if args.ncnn_options == "bench":  # the options benchncnn sets (benchmark/benchncnn.cpp, 2023)
        opt.lightmode = True
        opt.use_winograd_convolution = True
        opt.use_sgemm_convolution = True
        opt.use_int8_inference = True
        opt.use_fp16_packed = opt.use_fp16_storage = opt.use_fp16_arithmetic = True
        opt.use_int8_storage = opt.use_int8_arithmetic = True
        opt.use_packing_layout = True
    elif args.ncnn_options == "fp32":
        opt.use_fp16_packed = opt.use_fp16_storage = opt.use_fp16_arithmetic = False
        opt.use_bf16_storage = False
        opt.use_packing_layout = True
    elif args.ncnn_options != "default":
        raise SystemExit(f"count.py: --ncnn-options bench, fp32 or default, not {args.ncnn_options}")
    if net.load_param(args.ncnn) != 0 or net.load_model(args.ncnn[: -len(".param")] + ".bin") != 0:
        raise SystemExit(f"count.py: ncnn cannot load {args.ncnn}")
    inputs, outputs = list(net.input_names()), list(net.output_names())
    x = np.full(shape[1:], 0.01, dtype=np.float32)  # benchncnn fills its input with 0.01
    info.update(
        runtime_version=ncnn.__version__,
        ncnn_module=os.path.dirname(ncnn.__file__),
        inputs={inputs[0]: shape},
        outputs=outputs,
        ncnn_options={
            k: getattr(opt, k) for k in dir(opt) if k.startswith("use_") or k in ("lightmode", "num_threads")
        },
    )

    def call():
        # an ncnn.Mat made from an array neither copies nor owns it: x, held by this closure, outlives the call
        mat = ncnn.Mat(x)
        ex = net.create_extractor()
        ex.input(inputs[0], mat)
        for name in outputs:
            status, _ = ex.extract(name)
            if status != 0:
                raise RuntimeError(f"ncnn could not compute {name} (status {status})")

    return call


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--name", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--runtime", required=True, choices=["onnxruntime", "openvino", "ncnn"])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--cgtrack")
    group.add_argument("--onnx")
    group.add_argument("--ncnn")
    parser.add_argument("--shape")
    parser.add_argument("--arithmetic")
    parser.add_argument("--ov-precision", default="default")
    parser.add_argument("--ncnn-options", default="bench")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--calls", type=int, default=2)
    args = parser.parse_args()
    info = {
        "name": args.name,
        "runtime": args.runtime,
        "threads": args.threads,
        "calls": args.calls,
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpuinfo_features": next(
            (line.split(":", 1)[1].split() for line in open("/proc/cpuinfo") if line.startswith("Features")), []
        ),
    }
    t0 = time.time()
    import numpy  # noqa: F401  (the imports every kind shares, before marker 1)

    mark(1)
    if args.cgtrack:
        call = cgtrack_network(args, info)
    elif args.onnx:
        call = onnx_network(args, info)
    else:
        call = ncnn_network(args, info)
    mark(2)
    for i in range(args.calls + 1):
        mark(1000 + i)
        call()
    mark(1000 + args.calls + 1)
    info["emulated_wall_s"] = time.time() - t0  # emulation time: says nothing about a board
    with open(args.out + ".partial", "w") as f:
        json.dump(info, f, indent=1, default=str)
    os.replace(args.out + ".partial", args.out)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
