#!/usr/bin/python3
# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan batch (issue 26), against the real CLI on real stacks from the simulator:
#   batch_tests.py local LITHOSCAN          run -j 2, a re-run keeps done tasks, retries and timeouts,
#                                           bad job files (exit 2), the merge refused on partial results
#   batch_tests.py daemon LITHOSCAN CLUSTER LITHOSCAND
#                                           lithoscand with processing.offload: slurm (a kill -9 between)
#   batch_tests.py tunnel LITHOSCAN CLUSTER SOURCE_DIR
#                                           one tunnel by chainage tiles (prepare, a task per tile, merge),
#                                           locally and through Slurm when the cluster runs
#   batch_tests.py slurm LITHOSCAN CLUSTER  the same job through a real Slurm (the one-node cluster of
#                                           tests/slurm/slurm_cluster.sh): identical outputs to the local
#                                           run, a failing task (merge cancelled, status names it), a
#                                           refused submission that submits nothing; exits 77 without Slurm
import json
import os
import subprocess
import sys
import tempfile
import time

mode, cli = sys.argv[1], os.path.abspath(sys.argv[2])
failures = []


def check(cond, what):
    if not cond:
        failures.append(what)
        print("FAIL:", what)


def run(*args, env=None, timeout=300):
    return subprocess.run([cli, *args], capture_output=True, text=True, env=env, timeout=timeout)


def make_stacks(tmp, n):
    paths = []
    for i in range(n):
        folder = os.path.join(tmp, "stacks", f"s{i}")
        # Stacks that differ: size and slice count per index.
        r = run("acquire", "--sim", "--format", f"{80 + 8 * i}x{80 + 8 * i}", "--slices", str(12 + 2 * i),
                "--time-scale", "0", "--quiet", "--out", folder)
        assert r.returncode == 0, r.stderr
        paths.append(os.path.join(folder, "stack.ome.tif"))
    return paths


def write_job(tmp, name, text):
    path = os.path.join(tmp, name)
    with open(path, "w") as f:
        f.write(text)
    return path


def read(path, mode="rb"):
    with open(path, mode) as f:
        return f.read()


def task_outputs_equal(a, b, n):
    """mesh.ply byte for byte, report.json equal but for timings."""
    for k in range(n):
        da, db = (os.path.join(x, "tasks", f"{k:04d}", "output") for x in (a, b))
        check(read(os.path.join(da, "mesh.ply")) == read(os.path.join(db, "mesh.ply")), f"task {k}: mesh.ply differs")
        ra, rb = (json.loads(read(os.path.join(d, "report.json"), "r")) for d in (da, db))
        for r in (ra, rb):
            for key in [k2 for k2 in r if k2.endswith("_s") or "seconds" in k2 or "timing" in k2 or k2 in ("created", "host")]:
                r.pop(key)
        check(ra.get("counts") == rb.get("counts") and ra.get("porosity") == rb.get("porosity"), f"task {k}: report.json figures differ")


def local_tests(tmp):
    stacks = make_stacks(tmp, 3)
    job = write_job(tmp, "job.yaml", "command: reconstruct\ninputs: [stacks/*/stack.ome.tif]\nout: out-local\nretries: 1\n")
    r = run("batch", "run", job, "-j", "2")
    check(r.returncode == 0, f"batch run: exit {r.returncode}: {r.stderr}")
    out = os.path.join(tmp, "out-local")
    summary = json.loads(read(os.path.join(out, "summary.json"), "r"))
    check(len(summary["tasks"]) == 3, "summary.json lists 3 tasks")
    check([t["input"] for t in summary["tasks"]] == stacks, "tasks in input order (the glob sorted)")
    check(all(t["report"]["counts"]["faces"] > 0 for t in summary["tasks"]), "every task's report in the summary, with faces")
    csv = read(os.path.join(out, "summary.csv"), "r").splitlines()
    check(len(csv) == 4 and csv[0].startswith("index,input"), "summary.csv: a header and 3 rows")
    # The same outputs as running the command by hand.
    by_hand = os.path.join(tmp, "by-hand")
    r2 = run("reconstruct", stacks[1], "--out", by_hand)
    check(r2.returncode == 0, "reconstruct by hand")
    check(read(os.path.join(by_hand, "mesh.ply")) == read(os.path.join(out, "tasks", "0001", "output", "mesh.ply")),
          "a task's mesh.ply equals the command run by hand")
    # A re-run keeps done tasks (their task.json untouched) and merges again.
    before = read(os.path.join(out, "tasks", "0000", "task.json"))
    r = run("batch", "run", job, "-j", "2")
    check(r.returncode == 0 and read(os.path.join(out, "tasks", "0000", "task.json")) == before, "a re-run keeps the done tasks")
    st = run("batch", "status", out, "--json")
    check(st.returncode == 0 and json.loads(st.stdout)["merged"], "status: merged")

    # Run folders through `process`: the outputs go into RUN/results/<step>/, the summary has each step's report.
    job_p = write_job(tmp, "job-process.yaml", "command: process\ninputs: [stacks/s0, stacks/s2]\noptions: {steps: reconstruct}\nout: out-process\n")
    r = run("batch", "run", job_p, "-j", "2")
    check(r.returncode == 0, f"batch run of process: {r.stderr}")
    summary = json.loads(read(os.path.join(tmp, "out-process", "summary.json"), "r"))
    check(os.path.exists(os.path.join(tmp, "stacks", "s2", "results", "reconstruct", "mesh.ply")), "process wrote into the run folder")
    check(summary["tasks"][1]["report"]["reconstruct"]["counts"]["faces"] > 0, "the summary holds the step's report")
    bad_p = write_job(tmp, "bad-process.yaml", "command: process\ninputs: [stacks]\nout: o7\n")
    r = run("batch", "run", bad_p)
    check(r.returncode == 2 and "not a run folder" in r.stderr, f"process on a folder that is not a run: exit 2 ({r.stderr.strip()})")

    # A task over its timeout is killed and retried: 1 + retries attempts, then failed; no merge.
    job_t = write_job(tmp, "job-timeout.yaml",
                      f"command: reconstruct\ninputs: [{stacks[0]}]\nout: out-timeout\nretries: 2\ntask_timeout_s: 0.05\n")
    r = run("batch", "run", job_t)
    check(r.returncode == 1, f"a timed-out batch exits 1 (got {r.returncode})")
    check("does not run on partial results" in r.stderr and "task 0" in r.stderr, f"the refusal names the task: {r.stderr}")
    rec = json.loads(read(os.path.join(tmp, "out-timeout", "tasks", "0000", "task.json"), "r"))
    check(rec["state"] == "failed" and len(rec["attempts"]) == 3 and all(a["timed_out"] for a in rec["attempts"]),
          f"3 attempts, each timed out: {rec['attempts']}")
    check(not os.path.exists(os.path.join(tmp, "out-timeout", "summary.json")), "no summary of partial results")
    # Bad input to a task (exit 2) is not retried.
    with open(os.path.join(tmp, "junk.tif"), "wb") as f:
        f.write(b"II*\0not a tiff at all")
    job_b = write_job(tmp, "job-bad.yaml", f"command: reconstruct\ninputs: [{stacks[0]}, junk.tif]\nout: out-bad\nretries: 3\n")
    r = run("batch", "run", job_b)
    rec = json.loads(read(os.path.join(tmp, "out-bad", "tasks", "0001", "task.json"), "r"))
    check(r.returncode == 1 and rec["state"] == "failed" and len(rec["attempts"]) == 1 and rec["attempts"][0]["exit_code"] == 2,
          f"bad input: one attempt, exit 2: {rec}")
    check("junk.tif" in rec.get("log_tail", ""), "the failed task's log tail names its input")
    st = run("batch", "status", os.path.join(tmp, "out-bad"))
    check("failed" in st.stdout and "not a readable TIFF" in st.stdout, f"status shows the failure and its log tail: {st.stdout}")
    f = run("batch", "fetch", os.path.join(tmp, "out-bad"), "--to", os.path.join(tmp, "fetched"))
    check(f.returncode == 1 and "task(s) 1 failed" in f.stderr, f"fetch refuses a failed batch: {f.stderr}")

    # Bad job files: exit 2 with the file and key, nothing created.
    cases = {
        "missing input": ("command: reconstruct\ninputs: [nowhere.ome.tif]\nout: o1\n", "does not exist"),
        "glob matches nothing": ("command: reconstruct\ninputs: ['stacks/*/none.tif']\nout: o2\n", "matches no file"),
        "unknown command": ("command: explode\ninputs: [junk.tif]\nout: o3\n", "unknown command 'explode'"),
        "unknown key": ("command: reconstruct\ninputs: [junk.tif]\nout: o4\nretry: 2\n", "retry"),
        "--out in options": ("command: reconstruct\ninputs: [junk.tif]\nout: o5\noptions: [--out, x]\n", "--out is set by the batch"),
        "no out": ("command: reconstruct\ninputs: [junk.tif]\n", "out"),
        "twice": (f"command: reconstruct\ninputs: [{stacks[0]}, {stacks[0]}]\nout: o6\n", "named twice"),
    }
    for what, (text, expect) in cases.items():
        path = write_job(tmp, "bad.yaml", text)
        r = run("batch", "run", path)
        check(r.returncode == 2 and expect in r.stderr and "bad.yaml" in r.stderr, f"{what}: exit 2 naming it ({r.returncode}: {r.stderr.strip()})")
    check(not any(os.path.exists(os.path.join(tmp, f"o{i}")) for i in range(1, 7)), "a refused job creates no folder")
    # Another job into a folder that holds one is refused.
    job2 = write_job(tmp, "job-other.yaml", f"command: reconstruct\ninputs: [{stacks[0]}]\nout: out-local\n")
    r = run("batch", "run", job2)
    check(r.returncode == 2 and "holds another job" in r.stderr, f"another job's folder is refused: {r.stderr}")


def squeue_count(env, names="lithoscan-slurm,lithoscan-missing"):
    """Jobs of these batches known to Slurm, finished ones included (the fixture keeps them 600 s);
    other tests' jobs on the same cluster (the daemon's) do not count."""
    r = subprocess.run(["squeue", "-h", "--states=all", "-n", names], capture_output=True, text=True, env=env)
    return len(r.stdout.splitlines())


def slurm_tests(tmp, cluster):
    if os.path.exists(os.path.join(cluster, "unavailable")):
        print("no Slurm cluster:", read(os.path.join(cluster, "unavailable"), "r").strip())
        sys.exit(77)
    env = dict(os.environ, SLURM_CONF=os.path.join(cluster, "slurm.conf"))
    env["PATH"] = env.get("PATH", "") + ":/usr/sbin"
    stacks = make_stacks(tmp, 4)
    job_l = write_job(tmp, "local.yaml", "command: reconstruct\ninputs: [stacks/*/stack.ome.tif]\nout: out-local\n")
    job_s = write_job(tmp, "slurm.yaml", "command: reconstruct\ninputs: [stacks/*/stack.ome.tif]\nout: out-slurm\nretries: 1\n")
    t0 = time.monotonic()
    r = run("batch", "run", job_l, "-j", "2", env=env)
    local_s = time.monotonic() - t0
    check(r.returncode == 0, f"local run: {r.stderr}")
    t0 = time.monotonic()
    r = run("batch", "submit", "--slurm", job_s, "--json", "--time", "10:00", env=env)
    check(r.returncode == 0, f"submit: {r.stderr}")
    ids = json.loads(r.stdout)
    st = run("batch", "status", ids["array_job"], "--wait", "--timeout", "120", env=env, timeout=180)
    slurm_s = time.monotonic() - t0
    check(st.returncode == 0 and "merge: done" in st.stdout, f"status by the array job id waits for the merge: {st.stdout} {st.stderr}")
    print(f"4 stacks: local -j 2 {local_s:.1f} s, through Slurm {slurm_s:.1f} s (overhead {slurm_s - local_s:.1f} s)")
    task_outputs_equal(os.path.join(tmp, "out-local"), os.path.join(tmp, "out-slurm"), 4)
    script = read(os.path.join(tmp, "out-slurm", "slurm", "array.sh"), "r")
    check("#SBATCH --array=0-3" in script and "#SBATCH --time=10:00" in script, "the array script: 4 tasks, the time limit")
    fetched = os.path.join(tmp, "fetched")
    f = run("batch", "fetch", ids["merge_job"], "--to", fetched, env=env)
    check(f.returncode == 0 and os.path.exists(os.path.join(fetched, "0003_stack", "mesh.ply")) and os.path.exists(os.path.join(fetched, "summary.json")),
          f"fetch by the merge job id: {f.stderr}")

    # A failing task: the merge is cancelled, never run on partial results; status names the task.
    with open(os.path.join(tmp, "junk.tif"), "wb") as fh:
        fh.write(b"II*\0not a tiff at all")
    job_f = write_job(tmp, "fail.yaml", f"command: reconstruct\ninputs: [{stacks[0]}, junk.tif]\nout: out-fail\nretries: 1\n")
    r = run("batch", "submit", "--slurm", job_f, env=env)
    check(r.returncode == 0, f"submit of the failing job: {r.stderr}")
    st = run("batch", "status", os.path.join(tmp, "out-fail"), "--wait", "--timeout", "120", "--json", env=env, timeout=180)
    j = json.loads(st.stdout) if st.stdout.startswith("{") else {}
    check(st.returncode == 1, f"status --wait of a failed batch exits 1 ({st.returncode})")
    check(j.get("merge", "").startswith("cancelled"), f"the merge job was cancelled: {j.get('merge')}")
    check([t["state"] for t in j.get("tasks", [])] == ["done", "failed"] and "junk.tif" in j["tasks"][1].get("log_tail", ""),
          f"task 1 failed, with its log tail: {j.get('tasks')}")
    check(not os.path.exists(os.path.join(tmp, "out-fail", "summary.json")), "no summary of partial results")

    # Refused submissions submit nothing: an unknown partition, Slurm's commands missing, a missing input.
    n = squeue_count(env)
    r = run("batch", "submit", "--slurm", job_s.replace("slurm.yaml", "slurm.yaml"), "--partition", "nope", env=env)
    check(r.returncode == 2 and "no such partition" in r.stderr, f"unknown partition: exit 2 ({r.stderr.strip()})")
    r = run("batch", "submit", "--slurm", job_s, "--sbatch", os.path.join(tmp, "no", "sbatch"), env=env)
    check(r.returncode == 2 and "not found" in r.stderr, f"sbatch missing: exit 2 ({r.stderr.strip()})")
    bad = write_job(tmp, "missing.yaml", "command: reconstruct\ninputs: [gone.ome.tif]\nout: out-missing\n")
    r = run("batch", "submit", "--slurm", bad, env=env)
    check(r.returncode == 2 and "does not exist" in r.stderr, f"missing input: exit 2 ({r.stderr.strip()})")
    check(squeue_count(env) == n and not os.path.exists(os.path.join(tmp, "out-missing")), "nothing was submitted")


def tunnel_tests(tmp, cluster, source_dir):
    """One tunnel by chainage tiles: a prepare task, a task per tile, the tunnel's merge; locally and,
    when the test cluster runs, as Slurm jobs (prepare, an array after it, the merge after the array).
    Both give the files of a one-process `lithoscan tunnel --tile-length` run byte for byte."""
    scan = os.path.join(tmp, "scan")
    r = run("scan", "--profile", os.path.join(source_dir, "config", "sim-tunnel.yaml"), "--h-step", "0.6", "--v-step", "0.6", "--quiet", "--out", scan)
    assert r.returncode == 0, r.stderr
    ref = os.path.join(tmp, "ref")
    r = run("tunnel", os.path.join(scan, "scan.ply"), "--design", os.path.join(scan, "design.yaml"), "--tile-length", "12", "--quiet", "--out", ref)
    assert r.returncode == 0, r.stderr
    tiles = json.loads(read(os.path.join(ref, "report.json"), "r"))["tiles"]["count"]
    files = ("deviation.ply", "mesh.ply", "sections.csv", "deviation-map.png")

    def job(name, out):
        return write_job(tmp, name, f"command: tunnel\ninputs: [scan/scan.ply]\noptions: {{design: scan/design.yaml}}\n"
                                    f"tiles: {{length_m: 12}}\nout: {out}\nretries: 1\n")

    r = run("batch", "run", job("tiles-local.yaml", "out-tiles"), "-j", "2")
    check(r.returncode == 0, f"tiled batch run: {r.stdout} {r.stderr}")
    out = os.path.join(tmp, "out-tiles")
    for f in files:
        check(read(os.path.join(out, "output", f)) == read(os.path.join(ref, f)), f"local tiled batch: {f} differs from the one-process run")
    summary = json.loads(read(os.path.join(out, "summary.json"), "r"))
    check(len(summary["tasks"]) == tiles and summary["tiles"]["count"] == tiles, f"one task per tile ({tiles}): {summary.get('tiles')}")
    check(summary["report"]["tiles"]["count"] == tiles, "the tunnel's report in the summary")
    check(json.loads(read(os.path.join(out, "tasks", "prepare", "task.json"), "r"))["state"] == "done", "the prepare task is recorded")
    bad = write_job(tmp, "tiles-bad.yaml", "command: reconstruct\ninputs: [scan/scan.ply]\ntiles: {length_m: 12}\nout: out-bad\n")
    r = run("batch", "run", bad)
    check(r.returncode == 2 and "tiles: is for command tunnel" in r.stderr, f"tiles: with another command: exit 2 ({r.stderr.strip()})")

    if os.path.exists(os.path.join(cluster, "unavailable")):
        print("the Slurm part is skipped: no Slurm cluster:", read(os.path.join(cluster, "unavailable"), "r").strip())
        return
    env = dict(os.environ, SLURM_CONF=os.path.join(cluster, "slurm.conf"))
    env["PATH"] = env.get("PATH", "") + ":/usr/sbin"
    t0 = time.monotonic()
    r = run("batch", "submit", "--slurm", job("tiles-slurm.yaml", "out-tiles-slurm"), "--json", "--time", "10:00", env=env)
    check(r.returncode == 0, f"submit of the tiled job: {r.stderr}")
    if r.returncode != 0:
        return
    st = run("batch", "status", os.path.join(tmp, "out-tiles-slurm"), "--wait", "--timeout", "240", "--json", env=env, timeout=300)
    check(st.returncode == 0, f"the tiled batch through Slurm ends merged: {st.stdout} {st.stderr}")
    print(f"{tiles} tiles through Slurm (prepare, array, merge): {time.monotonic() - t0:.1f} s")
    out = os.path.join(tmp, "out-tiles-slurm")
    for f in files:
        check(read(os.path.join(out, "output", f)) == read(os.path.join(ref, f)), f"Slurm tiled batch: {f} differs from the one-process run")
    array = read(os.path.join(out, "slurm", "array.sh"), "r")
    check(f"#SBATCH --array=0-{tiles - 1}" in array, f"the array has one task per tile: {array}")
    check("--index prepare" in read(os.path.join(out, "slurm", "prepare.sh"), "r"), "the prepare job's script")
    check(json.loads(read(os.path.join(out, "slurm", "jobs.json"), "r")).get("prepare_job"), "jobs.json names the prepare job")


def daemon_tests(tmp, cluster, lithoscand):
    """lithoscand with processing.offload: slurm: the run is acquired without its steps, then its
    processing runs as a Slurm job; `offload` documents follow it, also across a kill -9 of the daemon."""
    if os.path.exists(os.path.join(cluster, "unavailable")):
        print("no Slurm cluster:", read(os.path.join(cluster, "unavailable"), "r").strip())
        sys.exit(77)
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "python"))
    import harness  # noqa: E402
    os.environ["SLURM_CONF"] = os.path.join(cluster, "slurm.conf")
    os.environ["PATH"] = os.environ.get("PATH", "") + ":/usr/sbin"
    storage = os.path.join(tmp, "storage")

    def config(partition="test"):
        path = os.path.join(tmp, "lithoscand.yaml")
        with open(path, "w") as f:
            f.write(f"processing:\n  offload: slurm\n  slurm: {{partition: {partition}, program: {cli}, poll_s: 0.3, retries: 1}}\n")
        return ["--config", path]

    def offload_state(d, run):
        _, r = d.get_json(f"/api/v1/runs/{run}")
        return ((r or {}).get("processing") or {}).get("offload", {})

    def wait_offload(d, run, states, timeout=120):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            o = offload_state(d, run)
            if o.get("state") in states:
                return o
            time.sleep(0.2)
        return offload_state(d, run)

    plan = harness.zstack_plan(slices=10, fmt=64, processing=("reconstruct",))
    d = harness.Daemon(lithoscand, storage, harness.confocal_profile(), extra=config()).start()
    try:
        status, body = d.post_json("/api/v1/runs", plan)
        check(status in (200, 201, 202), f"submit: {status} {body}")
        run = body["id"] if "id" in body else body["run_id"]
        d.wait_state(run, ("done", "failed"), timeout=120)
        o = wait_offload(d, run, ("submitted", "pending", "running", "merging", "done", "failed"), timeout=30)
        check(o.get("state") in ("submitted", "pending", "running", "merging", "done") and o.get("array_job"), f"offloaded: {o}")
        # kill -9 while the job may still be going: the next daemon follows it to its end.
        d.kill9()
        d = harness.Daemon(lithoscand, storage, harness.confocal_profile(), extra=config()).start()
        o = wait_offload(d, run, ("done", "failed"))
        check(o.get("state") == "done", f"the offloaded processing ended done: {o}")
        folder = os.path.join(storage, "runs", run)
        mesh = os.path.join(folder, "results", "reconstruct", "mesh.ply")
        check(os.path.exists(mesh), "the Slurm job wrote RUN/results/reconstruct/mesh.ply")
        docs = d.stream(run, timeout=30)
        states = [doc.get("doc", {}).get("state") for ev, doc in docs if doc.get("kind") == "offload" or ev == "offload"]
        check(states and states[0] == "submitted" and states[-1] == "done", f"offload documents on the run's stream: {states}")
        # The same result as processing the stored run here.
        copy = os.path.join(tmp, "copy")
        subprocess.run(["cp", "-r", folder, copy], check=True)
        subprocess.run(["rm", "-rf", os.path.join(copy, "results")], check=True)
        r = subprocess.run([cli, "process", copy, "--quiet"], capture_output=True, text=True)
        check(r.returncode == 0, f"process here: {r.stderr}")
        check(os.path.exists(os.path.join(copy, "results", "reconstruct", "mesh.ply")) and
              read(mesh) == read(os.path.join(copy, "results", "reconstruct", "mesh.ply")), "the offloaded mesh equals processing here")
    finally:
        d.kill9()
    # A refused submission: the run is done, its offload failed with the reason.
    d = harness.Daemon(lithoscand, storage, harness.confocal_profile(), extra=config("nope")).start()
    try:
        status, body = d.post_json("/api/v1/runs", plan)
        run = body["id"] if "id" in body else body["run_id"]
        d.wait_state(run, ("done", "failed"), timeout=120)
        o = wait_offload(d, run, ("failed",), timeout=30)
        check(o.get("state") == "failed" and "no such partition" in o.get("error", {}).get("message", ""), f"a refused offload says why: {o}")
    finally:
        d.kill9()


with tempfile.TemporaryDirectory() as tmp:
    if mode == "local":
        local_tests(tmp)
    elif mode == "slurm":
        slurm_tests(tmp, sys.argv[3])
    elif mode == "tunnel":
        tunnel_tests(tmp, sys.argv[3], sys.argv[4])
    else:
        daemon_tests(tmp, sys.argv[3], sys.argv[4])
if failures:
    print(f"{len(failures)} check(s) failed")
    sys.exit(1)
print("all checks passed")
