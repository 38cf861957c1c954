"""An xvc workflow file as shard-parallel work, for the engines that run it (workflows/Snakefile, scripts/xvc-slurm).

The steps, their arguments and their checks come from `xvc-run WORKFLOW --plan-json`, so the workflow file stays the
one source of truth. Phases: the steps before the first catalogue stage (render) run once; the consecutive catalogue
stages that take --shard (ingest ... extract) run per shard, each shard with its own catalogue
<workdir>/shards/<k>-of-<n>.sqlite, extracting into the shared output folder (crop files are named by content and
listing.txt is the union of the shards' parts); xvc-merge combines the shard catalogues into the workflow's
catalogue; the remaining steps (export, report, train) run on it. A step that succeeds leaves a marker file under
<workdir>/.xvc-shards/, which is how both engines know what is done.
"""
import json
import os
import shlex
import subprocess


class Plan:
    def __init__(self, workflow, shards, bin_dir, threads=1):
        if shards < 1:
            raise ValueError(f"shards must be >= 1, not {shards}")
        self.bin_dir = os.path.abspath(bin_dir)
        self.shards = shards
        self.threads = threads
        self.workflow = os.path.abspath(workflow)
        run = subprocess.run(
            [os.path.join(self.bin_dir, "xvc-run"), self.workflow, "--plan-json", "--bin-dir", self.bin_dir,
             "--log-level", "warn"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        if run.returncode != 0:
            raise RuntimeError(f"xvc-run --plan-json {self.workflow} failed:\n{run.stderr}")
        plan = json.loads(run.stdout)
        self.name = plan["workflow"]
        self.workdir = plan["workdir"]
        self.catalogue = plan["catalogue"]
        self.steps = plan["steps"]
        self.continue_on_unit_failure = plan["on_unit_failure"] == "continue"
        self.state = os.path.join(self.workdir, ".xvc-shards")
        first = next((i for i, s in enumerate(self.steps) if s["uses_catalogue"]), len(self.steps))
        end = first
        while end < len(self.steps) and self.steps[end]["shardable"]:
            end += 1
        self.prologue = list(range(0, first))
        self.sharded = list(range(first, end))
        self.epilogue = list(range(end, len(self.steps)))

    def shard_catalogue(self, k):
        return os.path.join(self.workdir, "shards", f"{k}-of-{self.shards}.sqlite")

    def command(self, i, shard=None):
        """Step i's shell command, run in the workdir. `shard` is an index, or a shell expression such as
        "$SLURM_ARRAY_TASK_ID" (left unquoted). Exit 3 (some units failed, recorded) counts as done unless the
        workflow says on_unit_failure: stop. Works under `set -e`."""
        step = self.steps[i]
        args = [shlex.quote(a) for a in step["arguments"]]
        if shard is not None:
            at = step["arguments"].index("--catalogue")
            k = str(shard)
            args[at + 1] = (shlex.quote(os.path.join(self.workdir, "shards", "")) + k + "-of-" + str(self.shards) +
                            ".sqlite")
            args += ["--shard", k + "/" + str(self.shards)]
        if step["accepts_threads"] and "--threads" not in step["arguments"]:
            args += ["--threads", str(self.threads)]
        line = " ".join([shlex.quote(step["binary"])] + args)
        ok = "[ $rc -eq 0 ]"
        if self.continue_on_unit_failure and step["uses_catalogue"]:
            ok += " || [ $rc -eq 3 ]"
        work = shlex.quote(self.workdir)
        return f"mkdir -p {work} && cd {work} && {{ {line} && rc=0 || rc=$?; {ok}; }}"

    def merge_command(self):
        return " ".join(shlex.quote(a) for a in [os.path.join(self.bin_dir, "xvc-merge"), "--into", self.catalogue] +
                        [self.shard_catalogue(k) for k in range(self.shards)])

    def marker(self, phase, i, shard=None):
        """phase: once | shard | after; i: the step index (None with phase "merge")."""
        if phase == "merge":
            return os.path.join(self.state, f"merged-{self.shards}.done")
        name = f"{i:02d}-{self.steps[i]['name']}.done"
        if phase == "shard":
            return os.path.join(self.state, f"shard-{shard}-of-{self.shards}", name)
        return os.path.join(self.state, phase, name)

    def last_marker(self):
        if self.epilogue:
            return self.marker("after", self.epilogue[-1])
        if self.sharded:
            return self.marker("merge", None)
        if self.prologue:
            return self.marker("once", self.prologue[-1])
        return None
