#!/usr/bin/env python3
"""Writes an airframe file (docs/airframe-format.md) from a PX4 ULog's initial parameters:
the control-allocation and output parameters `ustar import` and `ustar shadow` read.

Usage: .venv/bin/python scripts/airframe-from-ulog.py LOG.ulg "DESCRIPTION" > airframes/NAME.toml
"""

import os
import sys

from pyulog import ULog

PREFIXES = ("CA_AIRFRAME", "CA_SV_CS", "CA_ROTOR_COUNT", "PWM_MAIN_FUNC", "PWM_MAIN_MIN",
            "PWM_MAIN_MAX", "PWM_MAIN_DIS", "PWM_MAIN_REV", "SYS_AUTOSTART")


def main() -> None:
    log, description = sys.argv[1], sys.argv[2]
    ulog = ULog(log, message_name_filter_list=[])
    p = ulog.initial_parameters
    count = int(p.get("CA_SV_CS_COUNT", 0))
    rotors = int(p.get("CA_ROTOR_COUNT", 0))
    keep = {}
    for k, v in sorted(p.items()):
        if k.startswith("CA_SV_CS") and k != "CA_SV_CS_COUNT":
            if int(k[len("CA_SV_CS"):].split("_")[0]) >= count:
                continue
        if k.startswith("CA_ROTOR") and k.endswith("_AX") and int(k[8:-3]) < rotors:
            keep[k] = v
        if k.startswith(PREFIXES):
            keep[k] = v
    ver = ulog.msg_info_dict.get("ver_sw_release")
    print(f"# {description}")
    print(f"# Parameters as logged in {os.path.basename(log)} (PX4 release word {ver});")
    print("# written by scripts/airframe-from-ulog.py. Format: docs/airframe-format.md.")
    print(f'name = "{description}"')
    print("[params]")
    for k, v in keep.items():
        print(f"{k} = {v!r}" if isinstance(v, float) else f"{k} = {v}")


if __name__ == "__main__":
    main()
