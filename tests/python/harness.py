"""The Python tests' runner: `@test` functions, run in order, reported with a cargo-style
`test result:` line, which scripts/test.sh counts. ACSSIL is the binary given as argv[1]."""
import os
import subprocess
import sys
import traceback

ACSSIL = sys.argv[1] if len(sys.argv) > 1 else "acssil"
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TESTS = []


def test(f):
    TESTS.append(f)
    return f


def cli(*args):
    return subprocess.run([ACSSIL, *args], capture_output=True, text=True)


def main():
    passed = failed = 0
    for t in TESTS:
        try:
            t()
            print(f"test {t.__name__} ... ok")
            passed += 1
        except Exception:
            traceback.print_exc()
            print(f"test {t.__name__} ... FAILED")
            failed += 1
    status = "ok" if failed == 0 else "FAILED"
    print(f"test result: {status}. {passed} passed; {failed} failed")
    sys.exit(1 if failed else 0)
