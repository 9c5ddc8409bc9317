"""The bench scripts' shared argument parsing and input check (bench/robosuite/args.sh), run in a
real bash."""

import pathlib
import subprocess

ARGS = pathlib.Path(__file__).resolve().parents[2] / "bench" / "robosuite" / "args.sh"


def bash(script, *args):
    return subprocess.run(["bash", "-c", f'source "{ARGS}"; {script}', "bash", *args], capture_output=True, text=True)


def test_require_files_names_the_first_missing_input_and_what_makes_it(tmp_path):
    there = tmp_path / "there.hdf5"
    there.write_bytes(b"")
    gone = tmp_path / "gone.hdf5"
    done = bash('require_files "run make-it.sh first" "$1" "$2"; echo passed', str(there), str(gone))
    assert done.returncode == 1
    assert done.stderr.strip() == f"missing {gone}: run make-it.sh first"
    assert "passed" not in done.stdout
    # Without a hint, the path alone; with every input there, the script goes on.
    assert bash('require_files "" "$1"', str(gone)).stderr.strip() == f"missing {gone}"
    assert bash('require_files "hint" "$1"; echo passed', str(there)).stdout.strip() == "passed"


def test_bench_args_sets_flags_and_refuses_an_unknown_one_by_name():
    set_ = bash('out=a; steps=1; bench_args out steps -- "$@"; echo "$out $steps"', "--steps", "5")
    assert set_.stdout.strip() == "a 5"
    unknown = bash('bench_args out -- "$@"', "--stpes", "5")
    assert unknown.returncode == 2
    assert "unknown argument --stpes (this script takes --out)" in unknown.stderr
