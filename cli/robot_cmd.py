"""`sphere-track robot-emulator`: the robot's bridge played by the simulated plant (for trying and
testing `backend=robot` without the robot). Trailing arguments are Hydra overrides choosing the
robot, terrain, seed and the simulator's integration settings (`backend.*` of `backend=sim`).

`sphere-track robot-keygen --out FILE`: a fresh pre-shared key for the authenticated link
(protocol v2), written owner-only (0600)."""

from __future__ import annotations

import json
import os
import signal
import sys
from typing import Optional

import typer
from rich.console import Console

from sphere_track.compose import UserError, compose, to_plain

from sphere_track.cli.exit_codes import EXIT_BAD_INPUT  # noqa: E402
EXIT_CRASH_FAULT = 70  # the --crash-after fault: the process dies as a crashed bridge would

_err = Console(stderr=True)


def _say(line: str) -> None:
    # plain, flushed lines on stdout: tests and scripts wait for "bridge on ..." and "STOP received"
    print(f"robot-emulator: {line}", flush=True)


def robot_emulator(
    ctx: typer.Context,
    host: str = typer.Option("127.0.0.1", help="Address of the robot backend (where state frames go)."),
    port: int = typer.Option(47210, help="Port of the robot backend (backend.port)."),
    bridge_host: str = typer.Option("127.0.0.1", help="Address this bridge binds (backend.bridge_host)."),
    bridge_port: int = typer.Option(47211, help="Port this bridge binds (backend.bridge_port); 0 = any free port, printed."),
    loss: float = typer.Option(0.0, help="Fault: probability of dropping any datagram, each direction."),
    delay_ms: float = typer.Option(0.0, help="Fault: added one-way delay, each direction (ms)."),
    jitter_ms: float = typer.Option(0.0, help="Fault: uniform +- jitter on the delay (ms); > 20 ms reorders."),
    freeze_after: Optional[float] = typer.Option(None, help="Fault: freeze the state stream S s into a session."),
    crash_after: Optional[float] = typer.Option(None, help="Fault: die S s into a session (exit 70)."),
    hold_ms: float = typer.Option(100.0, help="Hold the last torque at most this long, then zero it (ms)."),
    duration: Optional[float] = typer.Option(None, help="Serve this many seconds, then exit (default: until Ctrl-C)."),
    key_file: Optional[str] = typer.Option(None, help="Pre-shared key (owner-only file from robot-keygen): speak the authenticated protocol v2."),
    insecure: bool = typer.Option(False, help="Allow the unauthenticated protocol v1 off loopback."),
) -> None:
    from sphere_track.backends.emulator import BridgeEmulator, Faults
    from sphere_track.backends.keyfile import KeyFileError, load_key
    from sphere_track.backends.sim import make_sim_backend
    from sphere_track.model.params import RobotParams
    from sphere_track.schema import ConfigError, check
    from sphere_track.schema.bridge import Bridge

    try:
        opts = Bridge.from_options(ctx.params)  # the options, and the link's loopback rule
        psk = load_key(key_file) if key_file is not None else None
        plain = to_plain(compose(list(ctx.args)))
        if plain["backend"]["name"] != "sim":
            raise UserError("the emulator is played by the simulator: its backend.* overrides are those "
                            f"of backend=sim (got backend={plain['backend']['name']})")
        check(plain)  # the simulated world, as `run` checks it: one line naming the key
        seed = plain["seed"]
        robot = RobotParams.from_config(plain["robot"])
        plant = make_sim_backend(plain["backend"], robot, plain["terrain"], seed)
        faults = Faults(loss=opts.loss, delay_ms=opts.delay_ms, jitter_ms=opts.jitter_ms,
                        freeze_after_s=opts.freeze_after, crash_after_s=opts.crash_after)
        emu = BridgeEmulator(
            plant, bind=(opts.bridge_host, opts.bridge_port), peer=(opts.host, opts.port), hold_s=opts.hold_ms / 1000.0,
            tau_max=(robot.tau_v_max, robot.tau_r_max), faults=faults, seed=seed, say=_say, psk=psk,
        )
    except (UserError, ConfigError, KeyFileError, OSError) as exc:  # OSError: an address that cannot be bound
        _err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_BAD_INPUT)

    def _stop(signum, frame):
        emu.stop_serving()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    bound = emu.address
    _say(f"bridge on {bound[0]}:{bound[1]}, state frames to {emu.peer[0]}:{emu.peer[1]} at 50 Hz "
         f"(terrain {plain['terrain']['name']}, seed {seed}, protocol v{2 if psk else 1}"
         f"{', authenticated' if psk else ''})")
    why = emu.serve(duration)
    if why == "crash":
        sys.stdout.flush()
        os._exit(EXIT_CRASH_FAULT)  # no cleanup, no goodbye: what a crashed bridge does
    emu.close()
    _say(f"exit ({why}); counters {json.dumps(emu.counters.as_dict())}")


def robot_keygen(
    out: str = typer.Option(..., "--out", help="Where to write the key (created with mode 0600)."),
    force: bool = typer.Option(False, "--force", help="Replace an existing file."),
) -> None:
    """Write a fresh 256-bit pre-shared key; give the same file to both ends (backend.key_file, the
    bridge's --key-file). The key itself is never printed."""
    from sphere_track.backends.keyfile import KEY_BYTES, KeyFileError, write_key

    try:
        path = write_key(out, force=force)
    except KeyFileError as exc:
        _err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        raise typer.Exit(EXIT_BAD_INPUT)
    print(f"wrote a {KEY_BYTES * 8}-bit robot link key to {path} (mode 0600); use it on both ends: "
          f"backend.key_file={path} and robot-emulator / bridge --key-file {path}")


def register(app: typer.Typer) -> None:
    app.command("robot-keygen", help="Write a pre-shared key for the authenticated robot link (mode 0600).")(robot_keygen)
    app.command(
        "robot-emulator",
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True},
        help="Serve the simulated plant as the robot's UDP bridge (for backend=robot); "
        "trailing arguments are Hydra overrides, e.g. terrain=flat seed=3.",
    )(robot_emulator)
