"""``leafprobe node registry|cnc|gimbal``: the RCOM registry and the robot's two nodes.

Each binds 127.0.0.1 unless ``--host`` says otherwise, on a free port unless ``--port`` is given,
registers with the registry at ``--registry`` (default 127.0.0.1:10101) and serves until SIGINT or
SIGTERM. With ``--json`` a node prints one JSON line ``{"topic", "address", "registry"}`` as soon
as it is reachable and registered (a script waits for that line), and nothing else on stdout.

Access (``leafprobe.rcom._auth``): bound beyond 127.0.0.1 a server requires the rig's token
(``--token-file``, else ``[rig.rcom] token_file``, else ``~/.config/leafprobe/rcom.token``,
generated at first start with mode 0600); ``--no-auth`` turns that off for ROMI's own clients and
says so loudly. On 127.0.0.1 the token is required only when one is configured. Browser origins
are refused unless listed with ``--allow-origin``.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from pathlib import Path
from typing import Annotated, Iterator, List, Optional

import typer

from leafprobe.cli._app import ConfigOption, JsonOption, app, emit_json, get_config, new_typer
from leafprobe.errors import ConfigError

node_app = new_typer("Run the RCOM registry and the robot's nodes (CNC node, gimbal/camera/sensor node).")
app.add_typer(node_app, name="node")

HostOption = Annotated[str, typer.Option("--host", help="Interface to bind (0.0.0.0 for every interface).")]
PortOption = Annotated[int, typer.Option("--port", help="TCP port; 0 picks a free one.")]
RegistryOption = Annotated[str, typer.Option("--registry", help="Registry HOST:PORT.")]
RegistryWaitOption = Annotated[
    float, typer.Option("--registry-wait", help="How long to wait for the registry at start-up, seconds.")]
TokenFileOption = Annotated[Optional[Path], typer.Option(
    "--token-file", help="The rig's RCOM token file (default: rig.rcom.token_file of the config, else "
    "~/.config/leafprobe/rcom.token); given here, the token is required even on 127.0.0.1.")]
NoAuthOption = Annotated[bool, typer.Option(
    "--no-auth", help="Require no token even when bound beyond 127.0.0.1 (for ROMI's own clients, which cannot "
    "send one): anyone on the network can then move the robot.")]
AllowOriginOption = Annotated[Optional[List[str]], typer.Option(
    "--allow-origin", help="A browser Origin allowed to connect (e.g. http://127.0.0.1:8050); repeatable. "
    "Every other browser origin is refused.")]
SpeedupOption = Annotated[
    float, typer.Option("--sim-speedup", help="Simulated devices: how much faster than real time they move "
                        "(inf = instantly).")]


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM while the block runs (the previous handlers are restored)."""
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)


def _access(host: str, token_file: Path | None, no_auth: bool, allow_origin: list[str] | None, config: Path | None,
            *, registry: bool = False):
    """The server's access policy and the token it sends to others, from the options and [rig.rcom]."""
    from leafprobe.rcom import DEFAULT_MAX_CONNECTIONS, client_token, server_auth

    rcom = get_config(config).rig.rcom
    explicit = token_file if token_file is not None else rcom.token_file
    auth = server_auth(host, token_file=explicit, no_auth=no_auth,
                       allow_origins=tuple(rcom.allow_origins) + tuple(allow_origin or ()),
                       max_connections=DEFAULT_MAX_CONNECTIONS * (2 if registry else 1))
    if auth.notice:
        import logging

        logging.getLogger(__name__).warning(auth.notice)
        typer.echo(f"WARNING: {auth.notice}", err=True)
    token = auth.policy.token
    if token is None and not no_auth:
        token = client_token(explicit)
    return auth, token


def _ready(topic: str, registry: str, json_: bool, devices: dict[str, str] | None = None):
    def on_ready(address: str) -> None:
        if json_:
            emit_json({"topic": topic, "address": address, "registry": registry}
                      | ({"devices": devices} if devices is not None else {}))
        else:
            typer.echo(f"{topic} node serving on ws://{address} (registered at {registry})")
    return on_ready


@node_app.command("registry")
def registry(
    host: HostOption = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port (librcom: 10101); 0 picks a free one.")] = 10101,
    discovery: Annotated[bool, typer.Option("--discovery", help="Also answer librcom's UDP discovery broadcast "
                                            "(who-has-the-registry-ip) on the same port number.")] = False,
    token_file: TokenFileOption = None,
    no_auth: NoAuthOption = False,
    allow_origin: AllowOriginOption = None,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Run the RCOM registry (topic -> address) until interrupted."""
    from leafprobe.rcom import RegistryServer

    auth, _ = _access(host, token_file, no_auth, allow_origin, config, registry=True)
    server = RegistryServer(host=host, port=port, discovery=discovery, policy=auth.policy)
    with _stop_on_signals() as stop:
        try:
            address = server.start()
        except OSError as err:
            raise ConfigError(f"cannot bind the registry to {host}:{port}: {err}; choose another --port") from None
        try:
            if json_:
                emit_json({"topic": "registry", "address": address,
                           "token_required": auth.policy.require_token})
            else:
                typer.echo(f"RCOM registry serving on ws://{address}"
                           + (f" (token required: {auth.token_file})" if auth.policy.require_token else ""))
            stop.wait()
        finally:
            server.stop()


@node_app.command("cnc")
def cnc(
    device: Annotated[str, typer.Option("--device", help="'sim' (digital twin) or a pyserial URL of the grbl "
                                        "controller (/dev/ttyUSB0, socket://127.0.0.1:PORT).")] = "sim",
    host: HostOption = "127.0.0.1",
    port: PortOption = 0,
    registry: RegistryOption = "127.0.0.1:10101",
    topic: Annotated[str, typer.Option("--topic", help="Registry topic.")] = "cnc",
    max_speed: Annotated[float, typer.Option("--max-speed", help="Speed of ROMI's relative speed 1.0, m/s.")] = 0.1,
    baudrate: Annotated[int, typer.Option("--baudrate", help="Serial baud rate (grbl: 115200).")] = 115200,
    sim_speedup: SpeedupOption = float("inf"),
    registry_wait: RegistryWaitOption = 20.0,
    token_file: TokenFileOption = None,
    no_auth: NoAuthOption = False,
    allow_origin: AllowOriginOption = None,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Run the CNC node: ROMI's cnc-* methods (metres, relative speed) over the CNC."""
    from leafprobe.devices.node_openers import cnc_opener
    from leafprobe.rcom.nodes import DeviceGuard, cnc_methods, serve_node

    rig = get_config(config).rig
    auth, token = _access(host, token_file, no_auth, allow_origin, config)
    guard = DeviceGuard("cnc", cnc_opener(device, rig, baudrate=baudrate, sim_speedup=sim_speedup))
    with _stop_on_signals() as stop:
        guard.open()
        try:
            methods = cnc_methods(guard, workspace=rig.workspace.to_workspace(), max_speed_m_s=max_speed)
            serve_node(methods, topic=topic, host=host, port=port, registry=registry, stop=stop,
                       on_ready=_ready(topic, registry, json_), registry_wait_s=registry_wait,
                       policy=auth.policy, token=token)
        finally:
            guard.close()


@node_app.command("gimbal")
def gimbal(
    device: Annotated[str, typer.Option("--device", help="Gimbal: 'sim' or the pyserial URL of the Feather M0.")] = "sim",
    camera: Annotated[str, typer.Option("--camera", help="Camera: 'sim' (rendered from the twin), "
                                        "'picamera2' or 'none'.")] = "sim",
    fluorometer: Annotated[str, typer.Option("--fluorometer", help="Fluorescence sensor: 'sim', 'serial' (with "
                                             "--ambit-device), a pyserial URL of the Ambit, or 'none'.")] = "sim",
    ambit_device: Annotated[Optional[str], typer.Option("--ambit-device", help="The Ambit's serial port for "
                                                        "--fluorometer serial (e.g. /dev/ttyUSB1).")] = None,
    ambit_baudrate: Annotated[int, typer.Option("--ambit-baudrate", help="The Ambit's baud rate.")] = 115200,
    allow_sim: Annotated[bool, typer.Option("--allow-sim", help="Allow simulated devices beside real ones "
                                            "(refused otherwise: pictures of a virtual plant on a real rig).")] = False,
    host: HostOption = "127.0.0.1",
    port: PortOption = 0,
    registry: RegistryOption = "127.0.0.1:10101",
    topic: Annotated[str, typer.Option("--topic", help="Registry topic.")] = "gimbal",
    cnc_topic: Annotated[str, typer.Option("--cnc-topic", help="Simulated camera: topic of the CNC node whose "
                                           "cnc-get-position places the camera.")] = "cnc",
    plant: Annotated[str, typer.Option("--plant", help="Simulated plant: kind.")] = "pilea",
    plant_seed: Annotated[int, typer.Option("--plant-seed", help="Simulated plant: seed.")] = 0,
    leaves: Annotated[Optional[int], typer.Option("--leaves", help="Simulated plant: number of leaves.")] = None,
    image_scale: Annotated[float, typer.Option("--image-scale", help="Simulated camera: picture scale "
                                               "(< 1: smaller pictures, scaled intrinsics).")] = 1.0,
    baudrate: Annotated[int, typer.Option("--baudrate", help="Serial baud rate of the gimbal port "
                                          "(never 1200: that reboots a Feather M0 into its bootloader).")] = 115200,
    sim_speedup: SpeedupOption = float("inf"),
    registry_wait: RegistryWaitOption = 20.0,
    token_file: TokenFileOption = None,
    no_auth: NoAuthOption = False,
    allow_origin: AllowOriginOption = None,
    config: ConfigOption = None,
    json_: JsonOption = False,
) -> None:  # numpydoc ignore=PR01
    """Run the gimbal node (the Pi Zero): gimbal-*, camera:* and fluo:* methods."""
    from leafprobe.devices.node_openers import gimbal_node_openers
    from leafprobe.rcom.nodes import DeviceGuard, gimbal_methods, serve_node

    cfg = get_config(config)
    auth, token = _access(host, token_file, no_auth, allow_origin, config)
    devices = gimbal_node_openers(cfg, gimbal=device, camera=camera, fluorometer=fluorometer,
                                  registry=registry, cnc_topic=cnc_topic, plant=plant, plant_seed=plant_seed,
                                  leaves=leaves, image_scale=image_scale, baudrate=baudrate,
                                  sim_speedup=sim_speedup, ambit_device=ambit_device,
                                  ambit_baudrate=ambit_baudrate, allow_sim=allow_sim, token=token)
    typer.echo(f"{topic} node devices: {devices.describe()}", err=True)
    guards = [DeviceGuard("gimbal", devices.gimbal),
              DeviceGuard("camera", devices.camera) if devices.camera is not None else None,
              DeviceGuard("fluorometer", devices.fluorometer) if devices.fluorometer is not None else None]
    with _stop_on_signals() as stop:
        try:
            for g in guards:
                if g is not None:
                    g.open()
            methods = gimbal_methods(*guards)
            serve_node(methods, topic=topic, host=host, port=port, registry=registry, stop=stop,
                       on_ready=_ready(topic, registry, json_, devices=devices.backends),
                       registry_wait_s=registry_wait, policy=auth.policy, token=token)
        finally:
            for g in guards:
                if g is not None:
                    g.close()
            devices.close()
