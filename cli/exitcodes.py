"""Exit codes of `ddmr`, one meaning each, so a script can tell a failed check from bad input.

EXIT_MEANINGS is the table docs/CLI.md prints (cli.docgen); CHECKS says, per command,
what "a check failed" (exit 1) means for it. tests/cli/test_cli_docs.py fails when a
command has no entry here.
"""

from __future__ import annotations

OK = 0
CHECK_FAILED = 1
BAD_INPUT = 2
VCAN_TIMEOUT = 124  # `ddmr vcan run`: the timeout killed CMD (or the VM)
VCAN_VM_FAILED = 125  # `ddmr vcan run`: the VM or its tools/image could not run CMD
INTERRUPTED = 130  # Ctrl-C outside a run that handles it
BROKEN_PIPE = 141  # stdout closed early (`ddmr ... | head`): 128 + SIGPIPE, as a shell reports it

EXIT_MEANINGS: tuple[tuple[int, str], ...] = (
    (OK, "success: the command ran and every check it makes passed"),
    (CHECK_FAILED, "the command ran but a check failed (per command below); its outputs are still written"),
    (BAD_INPUT, "bad input: an unknown option, a value out of range, a bad scenario file or an unwritable path; "
                "one `error:` line on stderr names the field, the value and the allowed range (after the usage "
                "line for an option argparse rejects); never a traceback"),
    (VCAN_TIMEOUT, "`ddmr vcan run` only: the command (or the VM) ran past `--timeout` and was killed"),
    (VCAN_VM_FAILED, "`ddmr vcan run` only: the QEMU VM, its tools or its image could not run the command"),
    (INTERRUPTED, "interrupted by Ctrl-C before the command could end cleanly"),
    (BROKEN_PIPE, "standard output was closed before the command finished writing (e.g. piped into `head`); "
                  "files it writes are unaffected, the rest of its printed output is dropped"),
)

# command path (as in `ddmr <path>`) -> what exit 1 means there; None: the command has no
# check and exits 0 whenever it ran.
CHECKS: dict[str, str | None] = {
    "sim": None,
    "paper": None,
    "study rates": None,
    "study encoders": None,
    "scenario new": None,
    "scenario check": "the trajectory is infeasible (`feasible` false: it needs more than the supply's voltage "
                      "or top wheel speed)",
    "tune": None,
    "vcan up": "vcan could not be brought up (3: needs root, 4: this kernel has no CAN)",
    "vcan run": "exits with CMD's own status (so 1 is whatever CMD meant by it); 124/125 as above",
    "vcan status": None,
    "vcan setup": None,
    "protocol export": None,
    "protocol busload": None,
    "protocol freshness-bound": None,
    "protocol set-node-id": "no boot of the drive on the new ID was seen (`changed` false; `reason` says why: no "
                            "drive on the old ID, not READY, or the ID not stored)",
    "hil run": "the run did not complete, a lockstep run's `matches_inprocess` is false, or link errors "
               "were counted (CRC, counter, DLC, implausible frames, feedback timeouts, safe stops, watchdog trips)",
    "params get": "no controller answered on the host link, or it refused a read (the reason on stderr)",
    "params set": "no controller answered, or it refused a word or the commit (the reason on stderr: the bounds, "
                  "NOT_DISABLED, CRC_MISMATCH, or the configuration check's code)",
    "params push": "no controller answered, or it refused a word or the commit (the reason on stderr)",
    "hil plant": None,
    "hil hub": None,
    "hil controller": "the controller did not complete its steps (`end_reason` is not `completed`)",
    "ros": "the robot was not at rest when the node closed (the controlled stop did not end within the "
           "`stop_timeout_s` parameter)",
    "demo": "the HIL run did not complete or does not match the in-process run",
    "sweep": None,
    "results": None,
    "montecarlo": "the serial re-run of a subset differs from the distributed run (`identical_to_serial` false)",
    "bench": None,
    "compare": "fixed point left its targets: an overflow event, or the max position deviation from "
               "float above `--max-position-deviation-mm` (default 1 mm), or the fixed tracking RMS more "
               "than 10 % away from the float one and farther from it than the floor run's max position deviation "
               "(float against itself, start moved by 1 um)",
    "firmware build": None,
    "firmware cycles": "a whole-run replay in QEMU was not bit-exact with the model (`all_bit_exact` false)",
    "faults": "a fault case failed its asserted bound (`all_passed` false)",
    "conformance": "a case that ran failed its bound (`all_passed` false); cases not run (a real bus without the "
                   "plant link, messages the protocol does not have yet) do not fail it",
    "firmware report": "the C is not bit-exact with the model on the host or on the Cortex-M4 "
                       "(`c_bit_exact` / `m4_bit_exact` false), at one of the optimisation levels "
                       "(`opt_levels_bit_exact` short of `opt_levels_checked`), or under the sanitizers "
                       "(`sanitizers_clean` false); or a MISRA finding outside the deviation record, or a "
                       "record entry that matches nothing (`misra_findings` / `misra_stale_deviations` "
                       "non-zero); or an Eva alarm (`eva_alarms` non-zero), with or without --json",
    "log inspect": "the log has no frame of the node (every frame another node's, or none: nothing of it was seen), "
                   "a frame of the node failed a check (CRC, DLC, counter), a message had a cycle-time gap, or a "
                   "finding on the nodes' behaviour (DriveIdentity/DriveConstants changed without a reboot, a "
                   "hardware fault left FAULT on a bare CLEAR_FAULT, CLEAR_FAULTs beyond the retry limit) "
                   "(`clean` false; `reasons` says which, one line each, and `findings` lists the frames)",
}
