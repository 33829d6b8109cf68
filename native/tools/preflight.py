"""What the native build needs, checked before pip runs CMake: one line naming what is missing, exit 1.

The build has no silent fallback (a machine without the compiled engines would run 10-20x slower and
still "pass"), so a missing piece stops `make setup` here instead of in the middle of a CMake log.
"""

from __future__ import annotations

import shutil
import sys
import sysconfig
from pathlib import Path


def missing() -> str | None:
    cxx = shutil.which("c++") or shutil.which("g++")
    if cxx is None:
        return "no C++17 compiler (c++ / g++): apt-get install g++"
    if shutil.which("cmake") is None and not (Path(sys.executable).parent / "cmake").exists():
        return "no cmake: pip install cmake (or apt-get install cmake)"
    prefix = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "include"
    for header, pkg in (
        ("pinocchio/multibody.hpp", "pin==4.1.0"),
        ("eigen3/Eigen/Core", "cmeel-eigen"),
        ("boost/crc.hpp", "pin==4.1.0 (cmeel-boost)"),
    ):
        if not (prefix / header).exists():
            return f"missing header {header} in {prefix}: pip install {pkg}"
    if not any((Path(d) / "openssl" / "hmac.h").exists() for d in ("/usr/include", "/usr/local/include")):
        return "missing header openssl/evp.h (OpenSSL's libcrypto, for the SecOC MAC): apt-get install libssl-dev"
    if not any((Path(d) / "msgpack.h").exists() for d in ("/usr/include", "/usr/local/include")):
        return "missing header msgpack.h (msgpack-c, for python-can's udp_multicast datagrams): apt-get install libmsgpack-dev"
    return None


if __name__ == "__main__":
    why = missing()
    if why is not None:
        print(f"make setup: cannot build the compiled engines: {why}", file=sys.stderr)
        sys.exit(1)
