#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
"""The soak: an accelerated unattended queue of mixed plans against a real lithoscand on the simulators,
with the simulators' faults injected at random and the daemon restarted (SIGTERM and kill -9) at random
moments. Then it checks what docs/reliability.md promises:

  * every run ends in a defined state (done, failed, aborted; interrupted only for a plan that says
    resume: false) and every run that is not done carries its reason (code and message);
  * nothing announced as stored is lost: the most slices (sectors) the API ever reported stored for a run
    are in its files (the OME-TIFF's pages, read back here; the sector files), the journal holds each of
    them exactly once, and a run that is done holds exactly its plan;
  * resources stay flat: RSS, open file descriptors and threads of the last daemon life (from
    /proc/<pid>) at its end are within --tolerance (5 %) of what they were after its first 50 runs.

Two phases: the first --chaos-fraction of the runs go through daemon lives of a few seconds each, each
life with its own random fault set, ended by SIGTERM or kill -9 at a random moment; the rest run in one
long life (three or more faults drawn the same way, no restart), where resources are sampled. The last
--hw-fraction of the restart phase runs on a second instrument: the xy stage is a Modbus controller
(lithoscan-modbus-sim on a loopback port, its --faults drawn per life: delay_ms, exception_address and
exception_code, no_reply_after, garbage, stuck_busy) and the laser scanner a udp-lidar VLP-16 fed by
lithoscan-vlp16-sim on loopback (--loss, --reorder, --garbage drawn per life). The queue runs dry before
the instrument changes, so no run is resumed on the other one.

  tools/soak.py --lithoscand build/release/bin/lithoscand --runs 500          # make soak
  tools/soak.py --lithoscand ... --runs 30                                      # make test (CTest)

Exit 0 when every check holds, 1 otherwise (each failure printed), 2 on bad arguments. A summary JSON
(runs per state and reason, restarts, faults, resources) goes to stdout's last line and to --summary.
"""

import argparse
import json
import os
import random
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

FINAL = {"done", "failed", "aborted", "interrupted"}

PROFILE = """name: Soak confocal
devices:
  - {{name: laser, role: laser_source, backend: sim-confocal}}
  - {{name: objectives, role: objective_turret, backend: sim-confocal}}
  - {{name: scanner, role: scan_head, backend: sim-confocal, settings: {{timeout_ms: 250}}}}
  - {{name: focus, role: focus_drive, backend: sim-confocal, settings: {{timeout_ms: 250}}}}
  - {{name: stage, role: xy_stage, backend: sim-confocal, settings: {{settle_ms: 1}}}}
  - {{name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}}
  - {{name: reflection, role: detector, backend: sim-confocal, channel: reflection}}
  - {{name: tls, role: laser_scanner, backend: sim-laser-scanner,
     settings: {{h_step_deg: 2, v_step_deg: 2, v_min_deg: -60, v_max_deg: 90, range_noise_m: 0.003,
                points_per_second: 488000, sector_deg: 10, max_range_m: 120, timeout_ms: 250}}}}
backends:
  sim-confocal:
    seed: {seed}
    time_scale: 0
    phantom: {{size_um: [1000, 1000, 300]}}
    stage: {{range_x_um: [-400, 400], range_y_um: [-400, 400], random_error_um: 5, repeatability_um: 0.3}}
{faults}  sim-laser-scanner:
    seed: {seed}
    time_scale: 0
    scene:
      type: tunnel
      design_file: {design}
      excavation: {{smooth_rms_m: 0.04, smooth_wavelength_m: 3.0, blocks_per_100m2: 3, block_size_m: [0.4, 1.6],
                   block_depth_m: [0.04, 0.14], max_abs_m: 0.2, mean_m: 0.03}}
      floor_roughness_m: 0.03
      face_offset_m: 0.6
      extend_start_m: 3.0
{laser_faults}runs: {{retry: {{attempts: 3, backoff_ms: 5, backoff_factor: 2}}}}
"""

# The Modbus and udp-lidar instrument: the same confocal, its xy stage a Modbus controller
# (config/modbus/example-stage.yaml served by lithoscan-modbus-sim) and its laser scanner a VLP-16.
PROFILE_HW = """name: Soak confocal with a Modbus stage and a VLP-16
devices:
  - {{name: laser, role: laser_source, backend: sim-confocal}}
  - {{name: objectives, role: objective_turret, backend: sim-confocal}}
  - {{name: scanner, role: scan_head, backend: sim-confocal, settings: {{timeout_ms: 250}}}}
  - {{name: focus, role: focus_drive, backend: sim-confocal, settings: {{timeout_ms: 250}}}}
  - {{name: stage, role: xy_stage, backend: modbus, map: stage, calibration: {{matrix: [[1, 0], [0, 1]]}}}}
  - {{name: fluorescence, role: detector, backend: sim-confocal, channel: fluorescence}}
  - {{name: reflection, role: detector, backend: sim-confocal, channel: reflection}}
  - {{name: lidar, role: laser_scanner, backend: udp-lidar,
     settings: {{bind_address: 127.0.0.1, port: {lidar_port}, sector_deg: 30, revolutions: 1, timeout_ms: 500}}}}
backends:
  sim-confocal:
    seed: {seed}
    time_scale: 0
    phantom: {{size_um: [1000, 1000, 300]}}
{faults}  modbus: {{description: {stage_map}, transport: tcp, host: 127.0.0.1, port: {modbus_port}, unit_id: 1,
           timeout_ms: 100, retries: 1}}
runs: {{retry: {{attempts: 3, backoff_ms: 5, backoff_factor: 2}}}}
"""
STAGE_MAP = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config", "modbus", "example-stage.yaml")


def log(msg):
    print(f"[soak {time.strftime('%H:%M:%S')}] {msg}", flush=True)


# ----------------------------------------------------------------------------------------------------
# The faults: the confocal simulator's knobs (simulators/confocal/src/backend.cpp). Each knob is drawn
# with its own probability; slice indices are per run, so a fault hits the runs with enough slices.

def draw_faults(rng, at_least=0):
    while True:
        f = draw_fault_set(rng)
        if len(f) >= at_least:
            return f


def draw_fault_set(rng):
    f = {}
    if rng.random() < 0.35:
        f["scan_timeout_at_slice"] = rng.randint(0, 9)
        f["scan_timeout_repeats"] = rng.choice([1, 1, 2, 5])  # 1-2: retried and recovered; 5: the run fails
    if rng.random() < 0.25:
        f["disconnect_at_slice"] = rng.randint(2, 12)
    if rng.random() < 0.25:
        f["stuck_focus_at_move"] = rng.randint(3, 80)
    if rng.random() < 0.25:
        f["corrupt_frame_at_slice"] = rng.randint(1, 12)
    if rng.random() < 0.2:
        f["extra_scan_ms"] = rng.choice([1, 3])
    # The laser scanner simulator's (simulators/laser_scanner/src/backend.cpp); sectors are per run.
    if rng.random() < 0.25:
        f["timeout_at_sector"] = rng.randint(0, 20)
    if rng.random() < 0.2:
        f["disconnect_at_sector"] = rng.randint(1, 30)
    return f


LASER_KNOBS = ("timeout_at_sector", "disconnect_at_sector", "extra_sector_ms")


MODBUS_INIT_REQUESTS = 4  # lithoscand's start reads the example stage in 4 requests (its modbus_requests counter); a 2-tile scan takes about 70


def draw_hw_faults(rng):
    """The confocal's faults (no stage or laser scanner knobs: those devices are real drivers here), the
    Modbus controller's (lithoscan-modbus-sim --faults, simulators/modbus_controller/src/controller.cpp) and
    the VLP-16 sender's (lithoscan-vlp16-sim --loss --reorder --garbage) for one daemon life."""
    confocal = {k: v for k, v in draw_fault_set(rng).items() if k not in LASER_KNOBS}
    modbus = {}
    if rng.random() < 0.3:
        modbus["delay_ms"] = rng.choice([5, 20, 60, 150])  # 150 > the driver's timeout_ms: 100
    if rng.random() < 0.25:
        # example-stage.yaml: holding 0/2 x/y target, 4 speed; input 0/2 positions, 4 status, 5 error; coil 0/1
        modbus["exception_address"] = rng.choice([0, 2, 4, 5])
        modbus["exception_code"] = rng.choice([2, 3, 4, 6])  # 6: server busy, retried by the driver
    if rng.random() < 0.1:
        modbus["no_reply"] = "true"  # (armed by after_requests below: silent from then on)
    elif rng.random() < 0.15:
        modbus["no_reply_after"] = MODBUS_INIT_REQUESTS + rng.randint(0, 200)  # (counted from the simulator's start)
    if rng.random() < 0.15:
        modbus["garbage"] = "true"
    if rng.random() < 0.15:
        modbus["stuck_busy"] = "true"
    if not modbus:  # (each life of this instrument soaks at least one controller fault)
        modbus = rng.choice([{"delay_ms": 150}, {"exception_address": 4, "exception_code": 2}, {"stuck_busy": "true"},
                             {"garbage": "true"}, {"no_reply": "true"}])
    # Armed after the daemon's start (its initialisation reads every register; a controller that fails
    # then keeps the daemon from starting, with the cause: not what this soaks) and a few more requests.
    modbus["after_requests"] = MODBUS_INIT_REQUESTS + rng.randint(0, 60)
    lidar = {}
    if rng.random() < 0.5:
        lidar["loss"] = rng.choice([0.01, 0.05, 0.3, 0.9])
    if rng.random() < 0.4:
        lidar["reorder"] = rng.choice([0.02, 0.1, 0.3])
    if rng.random() < 0.4:
        lidar["garbage"] = rng.choice([0.001, 0.02, 0.2])
    if not lidar:
        lidar["loss"] = rng.choice([0.01, 0.05, 0.3])
    return {"confocal": confocal, "modbus": modbus, "lidar": lidar}


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]
DESIGN = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "config", "designs", "example-circular.yaml")


def profile_text(seed, faults):
    def block(items):
        return "    faults: {" + ", ".join(f"{k}: {v}" for k, v in items) + "}\n" if items else ""
    confocal = [(k, v) for k, v in faults.items() if k not in LASER_KNOBS]
    laser = [(k, v) for k, v in faults.items() if k in LASER_KNOBS]
    return PROFILE.format(seed=seed, faults=block(confocal), laser_faults=block(laser), design=DESIGN)


def profile_hw_text(seed, confocal_faults, modbus_port, lidar_port):
    block = "    faults: {" + ", ".join(f"{k}: {v}" for k, v in confocal_faults.items()) + "}\n" if confocal_faults else ""
    return PROFILE_HW.format(seed=seed, faults=block, stage_map=STAGE_MAP, modbus_port=modbus_port, lidar_port=lidar_port)


# ----------------------------------------------------------------------------------------------------
# The plans: z-stacks without processing, with summary, with reconstruct; plans that say resume: false;
# tile scans (2 x 1 tiles on the simulated stage).

def draw_plan(rng, n, hw=False):
    if hw:
        # (tile scans move the Modbus stage, the lidar plans read the VLP-16: more of both)
        kind = rng.choices(["zstack", "zstack_summary", "noresume", "tiles", "lidar"], [16, 12, 7, 35, 30])[0]
    else:
        kind = rng.choices(["zstack", "zstack_summary", "zstack_reconstruct", "noresume", "tiles", "laser"], [26, 22, 18, 9, 13, 12])[0]
    if kind == "lidar":
        # One turn of the VLP-16 in 30 degree sectors: 12 sectors; its angles are the sensor's.
        return kind, {"kind": "laser_scan", "name": f"soak {n} lidar", "stations": [{"x": 0.0, "y": 0.0, "z": 1.2, "heading_deg": 0.0}],
                      "processing": []}
    if kind == "laser":
        # One station of the tunnel at 2 degree steps: 36 sectors.
        return kind, {"kind": "laser_scan", "name": f"soak {n} laser", "settings": {"h_step_deg": 2.0, "v_step_deg": 2.0},
                      "stations": [{"x": 19.2874, "y": -4.1597, "z": 54.9512, "heading_deg": 67.5}], "processing": [],
                      "time_scale": 0}
    channels = rng.choice([["fluorescence"], ["fluorescence", "reflection"]])
    slices = rng.randint(2, 14)
    plan = {"kind": "zstack", "name": f"soak {n} {kind}",
            "settings": {"objective": "20x", "laser_nm": 488, "format": 32, "scan_hz": 400, "channels": channels},
            "zstack": {"start_um": 0.0, "step_um": 1.0, "slices": slices}, "processing": [], "time_scale": 0}
    if kind == "zstack_summary":
        plan["processing"] = ["summary"]
    elif kind == "zstack_reconstruct":
        plan["settings"]["format"] = 64
        plan["settings"]["channels"] = ["fluorescence"]
        plan["zstack"]["slices"] = rng.randint(8, 14)
        plan["processing"] = ["reconstruct"]
    elif kind == "noresume":
        plan["resume"] = False
    elif kind == "tiles":
        plan["settings"]["zoom"] = 4
        plan["zstack"]["slices"] = rng.randint(2, 4)
        plan["tiles"] = {"grid": [2, 1], "overlap": 0.1, "order": "snake"}
        del plan["processing"]
    return kind, plan


# ----------------------------------------------------------------------------------------------------

def http(port, method, path, body=None, timeout=30):
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"} if data else {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        try:
            return e.code, json.loads(e.read() or b"null")
        except ValueError:
            return e.code, None


class Daemon:
    def __init__(self, exe, storage, profile):
        self.exe, self.storage, self.profile = exe, storage, profile
        self.proc = None
        self.port = 0

    def start(self):
        os.makedirs(self.storage, exist_ok=True)
        port_file = os.path.join(self.storage, "port")
        if os.path.exists(port_file):
            os.remove(port_file)
        logf = open(os.path.join(self.storage, "lithoscand.log"), "ab")
        env = {k: v for k, v in os.environ.items() if not k.startswith("LITHOSCAN_CRASH")}
        self.proc = subprocess.Popen([self.exe, "--listen", "127.0.0.1:0", "--storage", self.storage, "--profile", self.profile,
                                      "--port-file", port_file], stdout=logf, stderr=logf, env=env)
        logf.close()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"lithoscand exited {self.proc.returncode} at start (see {self.storage}/lithoscand.log)")
            try:
                with open(port_file) as f:
                    text = f.read().strip()
                if text:
                    self.port = int(text)
                    if http(self.port, "GET", "/healthz", timeout=5)[0] == 200:
                        return
            except (OSError, ValueError, urllib.error.URLError):
                pass
            time.sleep(0.02)
        raise RuntimeError("lithoscand did not answer /healthz within 60 s")

    def stop(self, sig):
        if not self.proc:
            return None
        self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout=90)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait()
        self.proc = None
        return rc

    def resources(self):
        pid = self.proc.pid
        rss = threads = 0
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1])
                elif line.startswith("Threads:"):
                    threads = int(line.split()[1])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
        return {"rss_kb": rss, "fds": fds, "threads": threads}


# ----------------------------------------------------------------------------------------------------
# The OME-TIFF read back: the pages (IFDs) of a classic TIFF or a BigTIFF, following the chain.

def tiff_pages(path):
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        return 0
    e = "<" if data[:2] == b"II" else ">"
    magic = struct.unpack(e + "H", data[2:4])[0]
    big = magic == 43
    off = struct.unpack(e + "Q", data[8:16])[0] if big else struct.unpack(e + "I", data[4:8])[0]
    pages, seen = 0, set()
    while off and off not in seen and off + (8 if big else 2) <= len(data):
        seen.add(off)
        n = struct.unpack(e + ("Q" if big else "H"), data[off:off + (8 if big else 2)])[0]
        entry, head = (20, 8) if big else (12, 2)
        nxt = off + head + n * entry
        if nxt + (8 if big else 4) > len(data):
            break
        pages += 1
        off = struct.unpack(e + ("Q" if big else "I"), data[nxt:nxt + (8 if big else 4)])[0]
    return pages


class Simulators:
    """lithoscan-modbus-sim and lithoscan-vlp16-sim for one daemon life of the Modbus and udp-lidar
    instrument, on loopback, with that life's faults; stopped when the life ends."""

    def __init__(self, a, work, n, faults):
        self.procs = []
        self.log_path = os.path.join(work, f"simulators-{n}.log")
        logf = open(self.log_path, "ab")
        fault_file = os.path.join(work, f"modbus-faults-{n}.yaml")
        with open(fault_file, "w") as f:
            f.write("{" + ", ".join(f"{k}: {v}" for k, v in faults["modbus"].items()) + "}\n")
        modbus = subprocess.Popen([a.modbus_sim, "--description", STAGE_MAP, "--port", "0", "--time-scale", "0",
                                   "--faults", fault_file], stdout=subprocess.PIPE, stderr=logf)
        self.procs.append(modbus)
        line = modbus.stdout.readline().decode().strip()  # "listening on 127.0.0.1:PORT"
        if not line.startswith("listening on ") or ":" not in line:
            self.stop()
            raise RuntimeError(f"lithoscan-modbus-sim did not start ({line!r}; see {self.log_path})")
        self.modbus_port = int(line.rsplit(":", 1)[1])
        self.lidar_port = free_udp_port()
        lidar = faults["lidar"]
        cmd = [a.vlp16_sim, "--port", str(self.lidar_port), "--seconds", "600", "--seed", str(n)]
        for k in ("loss", "reorder", "garbage"):
            if k in lidar:
                cmd += [f"--{k}", str(lidar[k])]
        self.procs.append(subprocess.Popen(cmd, stdout=logf, stderr=logf))
        logf.close()

    def stop(self):
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            if p.stdout:
                p.stdout.close()
        self.procs = []


class Soak:
    def __init__(self, a):
        self.a = a
        self.rng = random.Random(a.seed)
        self.runs = {}        # id -> {"kind", "plan", "announced", "state", ...}
        self.submitted = 0
        self.restarts = {"sigterm": 0, "kill9": 0}
        self.lives = []
        self.errors = []
        self.resources = {}
        self.storage = os.path.join(a.work, "storage")
        self.daemon = None
        self.sims = None
        self.hw = False       # the Modbus and udp-lidar instrument (the end of the restart phase)
        self.unavailable = False  # this life's instrument could not be reopened (plans refused)
        self.refused = 0          # plans refused so (submitted again in a later life)

    def error(self, msg):
        self.errors.append(msg)
        print(f"SOAK FAILURE: {msg}", flush=True)

    def new_life(self, at_least=0):
        profile = os.path.join(self.a.work, f"profile-{len(self.lives)}.yaml")
        if self.hw:
            faults = draw_hw_faults(self.rng)
            self.sims = Simulators(self.a, self.a.work, len(self.lives), faults)
            text = profile_hw_text(self.a.seed, faults["confocal"], self.sims.modbus_port, self.sims.lidar_port)
            faults = {k: v for k, v in faults.items() if v}
        else:
            faults = draw_faults(self.rng, at_least)
            text = profile_text(self.a.seed, faults)
        with open(profile, "w") as f:
            f.write(text)
        self.lives.append({"faults": faults, "instrument": "modbus+udp-lidar" if self.hw else "simulators"})
        self.daemon = Daemon(self.a.lithoscand, self.storage, profile)
        self.daemon.start()
        return faults

    def stop_daemon(self, sig):
        rc = self.daemon.stop(sig)
        if self.sims:
            self.sims.stop()
            self.sims = None
        return rc

    def poll(self):
        """Reads the run list once: the most stored each run was announced with, and the states."""
        status, j = http(self.daemon.port, "GET", "/api/v1/runs", timeout=30)
        if status != 200:
            return False
        for r in j["runs"]:
            rec = self.runs.get(r["id"])
            if rec is None:
                continue
            stored = r.get("slices_stored", r.get("sectors_stored", 0))
            rec["announced"] = max(rec["announced"], stored)
            rec["state"] = r["state"]
            rec["reason"] = r["reason"]
        return True

    def submit(self, n):
        for _ in range(n):
            if self.submitted >= self.a.runs:
                return
            kind, plan = draw_plan(self.rng, self.submitted, self.hw)
            status, j = http(self.daemon.port, "POST", "/api/v1/runs", plan)
            if self.hw and status != 201 and ((j or {}).get("error") or {}).get("code") == "not_initialized":
                # The Modbus stage failed again when the instrument was reopened after a failed run: the
                # queued runs fail with that cause and new plans are refused (never accepted, so nothing
                # to lose) until the daemon is restarted with the controller back: this life ends now.
                self.unavailable = True
                self.refused += 1
                return
            if status != 201:
                self.error(f"submitting plan {self.submitted} ({kind}) answered {status}: {j}")
                self.submitted += 1
                continue
            self.runs[j["id"]] = {"kind": kind, "plan": plan, "announced": 0, "state": "queued", "reason": None, "order": self.submitted}
            self.submitted += 1

    def pending(self):
        return [i for i, r in self.runs.items() if r["state"] not in FINAL]

    def final_count(self):
        return sum(1 for r in self.runs.values() if r["state"] in FINAL)

    def top_up(self):
        if len(self.pending()) < self.a.queue_depth:
            self.submit(self.a.queue_depth - len(self.pending()))

    def chaos(self, count, hw=False):
        """Daemon lives of random length, each with its own faults, each ended by SIGTERM or kill -9. The
        runs up to the count end before the next phase (no run is resumed on another instrument)."""
        self.hw = hw
        while self.submitted < count or self.pending():
            faults = self.new_life()
            life_s = self.rng.uniform(0.3, self.a.max_life_s)
            end = time.monotonic() + life_s
            self.unavailable = False
            while time.monotonic() < end and not self.unavailable:
                if self.submitted < count:
                    self.top_up()
                self.poll()
                if self.submitted >= count and not self.pending():
                    break
                time.sleep(0.03)
            sig = self.rng.choice([signal.SIGTERM, signal.SIGKILL])
            self.poll()
            rc = self.stop_daemon(sig)
            self.restarts["sigterm" if sig == signal.SIGTERM else "kill9"] += 1
            self.lives[-1].update({"seconds": round(life_s, 2), "ended_by": "SIGTERM" if sig == signal.SIGTERM else "kill -9",
                                   "exit": rc, "final_so_far": self.final_count(),
                                   "instrument_unavailable": self.unavailable})
            log(f"life {len(self.lives)}{' (modbus stage, udp-lidar)' if hw else ''}: {life_s:.1f} s, faults {faults or 'none'}, ended by {self.lives[-1]['ended_by']} "
                f"(exit {rc}); {self.final_count()} of {self.submitted} runs final")
            if sig == signal.SIGTERM and rc != 0:
                self.error(f"life {len(self.lives)}: SIGTERM exit status {rc}, not 0")

    def steady(self):
        """One long life: the rest of the runs, resources sampled after 50 of its runs and at its end."""
        self.hw = False
        faults = self.new_life(at_least=3)  # (a long life without faults would soak nothing)
        log(f"steady life: faults {faults or 'none'}, {self.a.runs - self.submitted} runs to go")
        start_final = self.final_count()
        while self.submitted < self.a.runs or self.pending():
            due = self.final_count() - start_final >= 50 * (len(self.resources.get("every_50", [])) + 1) - self.a.queue_depth
            if not due:
                self.top_up()  # (before a sample the queue runs dry: resources are read with the daemon idle)
            self.poll()
            done_here = self.final_count() - start_final
            if due and not self.pending():
                time.sleep(1.0)
                sample = dict(self.daemon.resources(), runs=done_here)
                self.resources.setdefault("every_50", []).append(sample)
                if "after_50" not in self.resources:
                    self.resources["after_50"] = sample
                log(f"resources after {done_here} runs of the steady life: {sample}")
            time.sleep(0.03)
        self.poll()
        time.sleep(1.0)  # idle: the last run's threads and files closed, and the poll's own connection
        self.resources["end"] = dict(self.daemon.resources(), runs=self.final_count() - start_final)
        log(f"resources at the end: {self.resources['end']}")
        rc = self.daemon.stop(signal.SIGTERM)
        self.lives[-1].update({"ended_by": "SIGTERM (end of the soak)", "exit": rc})
        if rc != 0:
            self.error(f"the steady life's SIGTERM exit status {rc}, not 0")

    def check(self):
        # A last life with no faults reads every run back through the API (journal) once more.
        profile = os.path.join(self.a.work, "profile-check.yaml")
        with open(profile, "w") as f:
            f.write(profile_text(self.a.seed, {}))
        self.daemon = Daemon(self.a.lithoscand, self.storage, profile)
        self.daemon.start()
        self.poll()
        for rid, r in sorted(self.runs.items(), key=lambda x: x[1]["order"]):
            what = f"run {rid} ({r['kind']}, plan {r['order']})"
            st = r["state"]
            if st not in FINAL:
                self.error(f"{what}: no final state ({st})")
                continue
            if st == "interrupted" and r["plan"].get("resume", True):
                self.error(f"{what}: interrupted although its plan resumes")
            if st != "done" and (not r["reason"] or not r["reason"].get("code") or not r["reason"].get("message")):
                self.error(f"{what}: {st} without a reason")
            laser = r["kind"] in ("laser", "lidar")
            unit = "sector" if laser else "slice"
            status, j = http(self.daemon.port, "GET", f"/api/v1/runs/{rid}")
            planned = j["progress"][f"{unit}s_planned"] if status == 200 else 0
            r["resumes"] = j.get("resumes", 0) if status == 200 else 0
            status, journal = http(self.daemon.port, "GET", f"/api/v1/runs/{rid}/journal")
            rows = [x["index" if laser else "slice"] for x in (journal or {}).get(f"{unit}s", [])]
            if len(rows) != len(set(rows)):
                self.error(f"{what}: a slice journalled twice: {sorted(rows)}")
            if sorted(rows) != list(range(len(rows))):
                self.error(f"{what}: the journal has gaps: {sorted(rows)}")
            if len(rows) < r["announced"]:
                self.error(f"{what}: {r['announced']} {unit}s announced stored, {len(rows)} journalled")
            folder = os.path.join(self.storage, "runs", rid)
            if laser:
                sdir = os.path.join(folder, "sectors")
                files = [f for f in os.listdir(sdir) if f.endswith(".ply")] if os.path.isdir(sdir) else []
                if len(files) < r["announced"]:
                    self.error(f"{what}: {r['announced']} sectors announced stored, {len(files)} sector files")
                if st == "done" and (len(rows) != planned or len(files) != planned):
                    self.error(f"{what}: done with {len(rows)} journalled and {len(files)} sector files, planned {planned}")
                continue
            channels = len(r["plan"]["settings"]["channels"])
            if r["kind"] == "tiles":
                tiles_dir = os.path.join(folder, "tiles")
                files = sorted(os.listdir(tiles_dir)) if os.path.isdir(tiles_dir) else []
                pages = sum(tiff_pages(os.path.join(tiles_dir, f)) for f in files if f.endswith(".ome.tif"))
            else:
                stack = os.path.join(folder, "stack.ome.tif")
                pages = tiff_pages(stack) if os.path.exists(stack) else 0
            if pages < r["announced"] * channels:
                self.error(f"{what}: {r['announced']} slices announced stored, the files hold {pages} pages of {channels} channel(s)")
            if st == "done":
                if len(rows) != planned or pages != planned * channels:
                    self.error(f"{what}: done with {len(rows)} journalled and {pages} pages, planned {planned} x {channels}")
                if r["kind"] == "zstack_reconstruct" and not os.path.exists(os.path.join(folder, "results/reconstruct/report.json")):
                    self.error(f"{what}: done without its model")
                if r["kind"] == "zstack_summary" and not os.path.isdir(os.path.join(folder, "results/summary")):
                    self.error(f"{what}: done without its summary")
        self.daemon.stop(signal.SIGTERM)
        if self.a.check_resources and "after_50" in self.resources:
            a, b = self.resources["after_50"], self.resources["end"]
            for k in ("rss_kb", "fds", "threads"):
                if b[k] > a[k] * (1 + self.a.tolerance):
                    self.error(f"{k} grew from {a[k]} after 50 runs to {b[k]} at the end (more than {self.a.tolerance:.0%})")
        elif self.a.check_resources:
            self.error("the steady life had fewer than 50 runs: resources not compared (use more --runs)")

    def summary(self):
        states, reasons = {}, {}
        for r in self.runs.values():
            states[r["state"]] = states.get(r["state"], 0) + 1
            if r["reason"]:
                key = f"{r['state']}: {r['reason'].get('code')}"
                reasons[key] = reasons.get(key, 0) + 1
        kinds = {}
        for r in self.runs.values():
            kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
        resumed = sum(1 for r in self.runs.values() if r.get("resumes", 0) > 0)
        return {"runs": len(self.runs), "states": states, "reasons": reasons, "plans": kinds, "restarts": self.restarts,
                "runs_resumed": resumed, "resumes": sum(r.get("resumes", 0) for r in self.runs.values()),
                "lives": len(self.lives), "lives_with_faults": sum(1 for x in self.lives if x["faults"]),
                "lives_modbus_udp_lidar": sum(1 for x in self.lives if x.get("instrument") == "modbus+udp-lidar"),
                "lives_instrument_unavailable": sum(1 for x in self.lives if x.get("instrument_unavailable")),
                "plans_refused_instrument_unavailable": self.refused,
                "resources": self.resources, "failures": len(self.errors), "seed": self.a.seed}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--lithoscand", required=True, help="the daemon to soak")
    p.add_argument("--runs", type=int, default=500)
    p.add_argument("--seed", type=int, default=19)
    p.add_argument("--chaos-fraction", type=float, default=0.4, help="the share of the runs that go through restarts")
    p.add_argument("--hw-fraction", type=float, default=0.4,
                   help="the share of the restart phase's runs on the Modbus stage and the udp-lidar (at its end)")
    p.add_argument("--modbus-sim", help="lithoscan-modbus-sim (default: beside --lithoscand)")
    p.add_argument("--vlp16-sim", help="lithoscan-vlp16-sim (default: beside --lithoscand)")
    p.add_argument("--max-life-s", type=float, default=4.0, help="the longest daemon life of the restart phase")
    p.add_argument("--queue-depth", type=int, default=4, help="runs kept queued")
    p.add_argument("--tolerance", type=float, default=0.05)
    p.add_argument("--check-resources", action="store_true", help="fail when a resource grew by more than --tolerance")
    p.add_argument("--work", help="folder for the storage and the logs (default: a temporary one, removed on success)")
    p.add_argument("--summary", help="write the summary JSON here too")
    a = p.parse_args()
    if a.runs < 1 or not (0 <= a.chaos_fraction <= 1) or not (0 <= a.hw_fraction <= 1) or not os.access(a.lithoscand, os.X_OK):
        print("soak.py: --runs must be >= 1, --chaos-fraction and --hw-fraction in [0, 1], --lithoscand an executable", file=sys.stderr)
        return 2
    bindir = os.path.dirname(os.path.abspath(a.lithoscand))
    a.modbus_sim = a.modbus_sim or os.path.join(bindir, "lithoscan-modbus-sim")
    a.vlp16_sim = a.vlp16_sim or os.path.join(bindir, "lithoscan-vlp16-sim")
    if a.hw_fraction > 0:
        for opt, exe in (("--modbus-sim", a.modbus_sim), ("--vlp16-sim", a.vlp16_sim)):
            if not os.access(exe, os.X_OK):
                print(f"soak.py: {opt}: {exe} is not an executable (build it, or --hw-fraction 0)", file=sys.stderr)
                return 2
    keep = a.work is not None
    a.work = a.work or tempfile.mkdtemp(prefix="lithoscan-soak-")
    os.makedirs(a.work, exist_ok=True)
    s = Soak(a)
    t0 = time.monotonic()
    try:
        chaos = int(round(a.runs * a.chaos_fraction))
        s.chaos(chaos - int(round(chaos * a.hw_fraction)))
        s.chaos(chaos, hw=True)
        s.steady()
        s.check()
    finally:
        if s.daemon and s.daemon.proc:
            s.daemon.stop(signal.SIGKILL)
        if s.sims:
            s.sims.stop()
    out = s.summary()
    out["seconds"] = round(time.monotonic() - t0, 1)
    text = json.dumps(out)
    if a.summary:
        with open(a.summary, "w") as f:
            f.write(json.dumps(out, indent=2) + "\n")
    log(f"{len(s.errors)} failures; work folder {a.work}")
    print(text, flush=True)
    if not s.errors and not keep:
        shutil.rmtree(a.work, ignore_errors=True)
    return 1 if s.errors else 0


if __name__ == "__main__":
    sys.exit(main())
