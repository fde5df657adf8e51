#!/usr/bin/env python3
"""End-to-end check of a running `grindvis serve` from Python.

Shares no code with the Rust project: the gRPC stubs are generated at run time from
proto/grindvis/v1/vision.proto with grpcio-tools into a temporary directory.

    python client.py --addr 127.0.0.1:50051 --proto-dir proto --scene DIR \
        --calibrate-request deploy/examples/calibrate-request.json \
        --transform-request deploy/examples/transform-request.json

DIR must be the server's --scan-dir and hold sample.ply, scan.ply and truth.json as written
by `cargo run --release --example write_scene -- DIR`. Every step prints what it did and
checks a real outcome; the first failed check ends the run with exit status 1.
"""

import argparse
import importlib
import json
import math
import os
import sys
import tempfile

import grpc
import grpc_tools
from grpc_tools import protoc
from google.protobuf import json_format
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2

TIMEOUT_S = 60.0
VISION_SERVICE = "grindvis.v1.VisionService"
HEALTH_SERVICE = "grpc.health.v1.Health"
# The server offers reflection v1. grpcio-reflection only ships v1alpha message classes,
# but v1 and v1alpha messages are wire-identical, so they can be sent to the v1 method path.
REFLECTION_V1_METHOD = "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo"
# Tracker measurement of the held-out sphere in deploy/examples/transform-request.json (mm).
HELD_OUT_BASE = (733.954, 248.390, 254.984)


class CheckFailed(Exception):
    pass


def check(condition, message):
    if not condition:
        raise CheckFailed(message)


def step(title):
    print(f"\n== {title}", flush=True)


def load_stubs(proto_dir):
    """Generates vision_pb2 / vision_pb2_grpc into a temp dir and imports them."""
    out_dir = tempfile.mkdtemp(prefix="grindvis-stubs-")
    well_known = os.path.join(os.path.dirname(grpc_tools.__file__), "_proto")
    rc = protoc.main([
        "grpc_tools.protoc",
        f"-I{proto_dir}",
        f"-I{well_known}",
        f"--python_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        os.path.join(proto_dir, "grindvis", "v1", "vision.proto"),
    ])
    if rc != 0:
        raise CheckFailed(f"protoc failed with status {rc}")
    sys.path.insert(0, out_dir)
    pb2 = importlib.import_module("grindvis.v1.vision_pb2")
    pb2_grpc = importlib.import_module("grindvis.v1.vision_pb2_grpc")
    return pb2, pb2_grpc


def point_segment_distance(p, a, b):
    ab = [b[i] - a[i] for i in range(3)]
    ap = [p[i] - a[i] for i in range(3)]
    denom = sum(c * c for c in ab)
    t = 0.0 if denom == 0.0 else max(0.0, min(1.0, sum(ap[i] * ab[i] for i in range(3)) / denom))
    closest = [a[i] + t * ab[i] for i in range(3)]
    return math.dist(p, closest)


def distance_to_polylines(p, polylines):
    best = math.inf
    for line in polylines:
        if len(line) == 1:
            best = min(best, math.dist(p, line[0]))
        for a, b in zip(line, line[1:]):
            best = min(best, point_segment_distance(p, a, b))
    return best


def expect_error(call, request, code, what):
    try:
        call(request, timeout=TIMEOUT_S)
    except grpc.RpcError as err:
        got = err.code()
        check(got == code, f"{what}: expected {code.name}, got {got.name}: {err.details()}")
        print(f"{what}: {got.name} ({err.details()})")
        return
    raise CheckFailed(f"{what}: expected {code.name}, but the call succeeded")


def list_services_by_reflection(channel):
    call = channel.stream_stream(
        REFLECTION_V1_METHOD,
        request_serializer=reflection_pb2.ServerReflectionRequest.SerializeToString,
        response_deserializer=reflection_pb2.ServerReflectionResponse.FromString,
    )
    request = reflection_pb2.ServerReflectionRequest(list_services="")
    responses = list(call(iter([request]), timeout=TIMEOUT_S))
    check(len(responses) == 1, f"expected one reflection response, got {len(responses)}")
    response = responses[0]
    check(
        response.WhichOneof("message_response") == "list_services_response",
        f"unexpected reflection response: {response}",
    )
    return [s.name for s in response.list_services_response.service]


def run(args):
    pb2, pb2_grpc = load_stubs(args.proto_dir)
    with open(os.path.join(args.scene, "truth.json")) as f:
        truth = json.load(f)
    crests = truth["crests"]

    channel = grpc.insecure_channel(
        args.addr,
        options=[("grpc.max_receive_message_length", 256 << 20), ("grpc.max_send_message_length", 256 << 20)],
    )
    grpc.channel_ready_future(channel).result(timeout=TIMEOUT_S)
    vision = pb2_grpc.VisionServiceStub(channel)

    step("a. services by reflection (grpc.reflection.v1)")
    services = list_services_by_reflection(channel)
    print("services:", ", ".join(services))
    for name in (VISION_SERVICE, HEALTH_SERVICE):
        check(name in services, f"{name} is not listed by reflection")

    step("b. health")
    health = health_pb2_grpc.HealthStub(channel)
    for service in ("", VISION_SERVICE):
        status = health.Check(health_pb2.HealthCheckRequest(service=service), timeout=TIMEOUT_S).status
        name = health_pb2.HealthCheckResponse.ServingStatus.Name(status)
        print(f"health {service or '(server)'!r}: {name}")
        check(status == health_pb2.HealthCheckResponse.SERVING, f"health of {service!r} is {name}")

    step("c. PutWorkpiece demo-part from sample.ply")
    workpiece = vision.PutWorkpiece(
        pb2.PutWorkpieceRequest(id="demo-part", sample=pb2.PointCloud(path="sample.ply")), timeout=TIMEOUT_S
    )
    print(f"workpiece {workpiece.id}: {workpiece.sample_points} sample points")
    check(workpiece.id == "demo-part", f"workpiece id is {workpiece.id!r}")
    check(workpiece.sample_points > 0, "sample_points is 0")

    step("d. Detect demo-part in scan.ply (path)")
    detect = vision.Detect(
        pb2.DetectRequest(workpiece="demo-part", scan=pb2.PointCloud(path="scan.ply")), timeout=TIMEOUT_S
    )
    reg = detect.registration
    print(
        f"fitness {reg.fitness:.3f}, inlier rmse {reg.inlier_rmse_mm:.3f} mm, "
        f"{len(detect.targets)} target(s), {detect.timings.total_ms:.0f} ms"
    )
    check(reg.fitness >= 0.9, f"registration fitness {reg.fitness:.3f} < 0.9")
    check(len(detect.targets) >= 1, "no machining targets")
    first = detect.targets[0]
    check(len(first.path) > 0, "the first target has an empty path")
    worst = max(
        distance_to_polylines((pp.position.x, pp.position.y, pp.position.z), crests) for pp in first.path
    )
    print(f"first target: {len(first.path)} path points, {first.length_mm:.1f} mm; worst distance to the crest {worst:.3f} mm")
    check(worst <= 1.0, f"a path point of the first target is {worst:.3f} mm from the truth crest (limit 1.0 mm)")

    step("e. Detect demo-part with scan.ply sent as file bytes")
    with open(os.path.join(args.scene, "scan.ply"), "rb") as f:
        scan_bytes = f.read()
    inline = vision.Detect(
        pb2.DetectRequest(workpiece="demo-part", scan=pb2.PointCloud(file=scan_bytes)), timeout=TIMEOUT_S
    )
    print(f"{len(scan_bytes)} bytes sent: fitness {inline.registration.fitness:.3f}, {len(inline.targets)} target(s)")
    check(
        len(inline.targets) == len(detect.targets),
        f"{len(inline.targets)} targets from the file bytes, {len(detect.targets)} from the path",
    )

    step("f. Calibrate (activate)")
    with open(args.calibrate_request) as f:
        cal_request = json_format.Parse(f.read(), pb2.CalibrateRequest())
    cal_request.activate = True
    cal = vision.Calibrate(cal_request, timeout=TIMEOUT_S)
    ident = cal.identifiability
    print(
        f"calibration {cal.calibration.id}: {len(cal_request.observations)} observations, rank {ident.rank}/"
        f"{ident.parameters}, fit mean {cal.fit.mean_mm:.4f} mm, rms {cal.fit.rms_mm:.4f} mm, "
        f"max {cal.fit.max_mm:.4f} mm, active {cal.calibration.active}"
    )
    check(ident.rank == 21, f"identifiability rank {ident.rank} != 21")
    check(cal.fit.mean_mm < 0.1, f"fit mean {cal.fit.mean_mm:.4f} mm >= 0.1 mm")
    check(cal.calibration.id != "", "the calibration has no id")

    step("g. Transform the held-out sphere center")
    with open(args.transform_request) as f:
        tr_request = json_format.Parse(f.read(), pb2.TransformRequest())
    tr = vision.Transform(tr_request, timeout=TIMEOUT_S)
    check(len(tr.points) == 1, f"expected 1 transformed point, got {len(tr.points)}")
    p = (tr.points[0].x, tr.points[0].y, tr.points[0].z)
    error = math.dist(p, HELD_OUT_BASE)
    print(
        f"base ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm vs tracker "
        f"({HELD_OUT_BASE[0]:.3f}, {HELD_OUT_BASE[1]:.3f}, {HELD_OUT_BASE[2]:.3f}): {error:.3f} mm "
        f"with calibration {tr.calibration_id}"
    )
    check(error <= 0.3, f"transformed point is {error:.3f} mm from the tracker (limit 0.3 mm)")
    check(
        tr.calibration_id == cal.calibration.id,
        f"Transform used calibration {tr.calibration_id!r}, not the new one {cal.calibration.id!r}",
    )

    step("h. error codes")
    expect_error(
        vision.Detect,
        pb2.DetectRequest(workpiece="no-such-part", scan=pb2.PointCloud(path="scan.ply")),
        grpc.StatusCode.NOT_FOUND,
        "Detect workpiece 'no-such-part'",
    )
    expect_error(
        vision.Detect,
        pb2.DetectRequest(workpiece="demo-part", scan=pb2.PointCloud(path="../../etc/passwd")),
        grpc.StatusCode.PERMISSION_DENIED,
        "Detect scan.path '../../etc/passwd'",
    )
    channel.close()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--addr", required=True, help="server address, e.g. 127.0.0.1:50051")
    parser.add_argument("--proto-dir", required=True, help="directory holding grindvis/v1/vision.proto")
    parser.add_argument("--scene", required=True, help="scene directory (the server's --scan-dir)")
    parser.add_argument("--calibrate-request", required=True, help="proto3-JSON CalibrateRequest")
    parser.add_argument("--transform-request", required=True, help="proto3-JSON TransformRequest")
    args = parser.parse_args()
    try:
        run(args)
    except CheckFailed as err:
        print(f"\nCHECK FAILED: {err}", file=sys.stderr)
        return 1
    except grpc.RpcError as err:
        print(f"\nRPC FAILED: {err.code().name}: {err.details()}", file=sys.stderr)
        return 1
    except (OSError, ValueError, KeyError, json_format.ParseError) as err:
        print(f"\nFAILED: bad input: {err!r}", file=sys.stderr)
        return 1
    except grpc.FutureTimeoutError:
        print(f"\nFAILED: could not connect to {args.addr} within {TIMEOUT_S:.0f} s", file=sys.stderr)
        return 1
    print("\nall client checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
