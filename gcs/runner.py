"""From command-line options to a ready `Campaign` (shared by `gcs fly` and `gcs tui`).

`open_campaign(options)` validates the whole configuration and the first setpoint series, starts
the embedded simulator for `--sim` (PX4 SITL for `--sitl`, `gcs.sitl`), creates (or reopens
for `--resume`) the session folder, and on exit shuts the campaign down (land, disarm,
summary) and stops the simulator, whatever happened in between.
"""

from __future__ import annotations

import contextlib
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from gcs.engine.campaign import Campaign
from gcs.options import parse_overrides
from gcs.simproc import SimProcess

__all__ = [
    "FlyOptions", "build_fly_plan", "load_effective_config", "open_campaign", "parse_overrides",
    "with_endpoints",
]  # fmt: skip


@dataclass
class FlyOptions:
    """What `gcs fly` / `gcs tui` were asked to do."""

    config: str | None = None  # TOML file
    out: str | None = None  # session root (default: session.root of the config)
    sim: bool = False
    sitl: bool = False  # PX4 SITL (gcs.sitl.process.SitlProcess, the [sitl] table)
    trials: int = 3  # total trials of the campaign (a resumed one flies the rest)
    resume: str | None = None  # session folder to continue
    land_between_trials: bool = False
    overrides: dict[str, Any] = field(default_factory=dict)  # dotted key -> value
    sim_faults: Sequence[str] = ()  # `mockpx4 --fault` specs (tests, demos)
    sim_log: str | None = None  # where the simulator's log goes
    record: bool = True  # False: no session folder (gcs px4)


def read_text(path: str | Path, what: str, parse=None) -> str:
    """Bounded, UTF-8 only, checked by `parse` if given; errors name `what` and the file
    (`gcs.textfiles`), never its content."""
    from gcs import textfiles

    return textfiles.read_text(path, what, parse=parse)


def load_effective_config(options: FlyOptions, extra: dict[str, Any] | None = None, session=None):
    """The validated configuration (user file, or the resumed session's, plus overrides);
    `session`: the resumed `gcs.session.Session` when the caller opened it already. What it
    accepts but warns about (`mission.config.config_warnings`: a MAVLink link beyond this
    computer) is printed once as ``warning: ...`` (not with `--sim`, which replaces the link).

    Raises `mission.config.ConfigError` naming the key (an empty `--config`, `--resume` or
    `--out` path among them), or ValueError for unreadable files."""
    from gcs.options import print_warnings
    from mission.config import ConfigError, config_warnings, load_config

    for flag, path in (("--config", options.config), ("--resume", options.resume),
                       ("--out", options.out)):  # fmt: skip
        if path is not None and not str(path).strip():
            raise ConfigError(flag, "an empty path: name one, or leave the option out")
    text, source = None, "<config>"
    if options.resume:
        from gcs.session import Session

        session = Session.open(options.resume) if session is None else session
        text, source = session.config_text(), str(session.path / "config.toml")
    elif options.config:
        text, source = read_text(options.config, "--config"), f"--config {options.config}"
    overrides = dict(options.overrides)
    if extra:
        for table, values in extra.items():
            for key, value in values.items():
                overrides[f"{table}.{key}"] = value
    cfg = load_config(text, overrides, source=source)
    if not (options.sim or options.sitl):
        print_warnings(config_warnings(cfg))
    return cfg


def _side_texts(cfg, resume=None) -> tuple[str | None, str | None]:
    """The texts of `trajectory.file` and of the model: the resumed session's own model.toml
    (`resume`: a `gcs.session.Session` or its folder), else `model.file`. The Zenoh
    configuration `mocap.zenoh_config` is checked here too (read, bounded, valid for Zenoh),
    before a flight creates anything: ConfigError naming the key and the file."""
    from gcs.engine.records import resume_model_text
    from mission.config import ConfigError
    from mission.model_file import parse_model
    from mission.trajectory import from_csv

    if cfg.mocap.source == "zenoh" and cfg.mocap.zenoh_config:
        from gcs.mocap.zenoh_config import check_zenoh_config

        try:
            check_zenoh_config(cfg.mocap.zenoh_config)
        except ValueError as exc:
            why = str(exc).removeprefix("mocap.zenoh_config: ")
            raise ConfigError("mocap.zenoh_config", why) from None
    csv_text = None
    if cfg.trajectory.shape == "csv":
        csv_text = read_text(cfg.trajectory.file, "trajectory.file", parse=from_csv)
    if resume:  # the session's own model.toml, never model.file (it may have changed)
        from gcs.session import Session

        session = Session.open(resume) if isinstance(resume, str | Path) else resume
        return csv_text, resume_model_text(session)
    model_text = None
    if cfg.model.file:
        model_text = read_text(cfg.model.file, "model.file", parse=parse_model)
    return csv_text, model_text


def _check_storage(options: FlyOptions, cfg, grid) -> None:
    from gcs.engine.records import check_storage_for

    check_storage_for(cfg, grid, options.resume or options.out or cfg.session.root, options.sim)


def build_fly_plan(options: FlyOptions, session=None):
    """The one checked `mission.plan.Plan` of `options` (configuration, trajectory, grid,
    model, learner, U_0's setpoints) and the storage check: everything is refused here,
    before anything starts. `session`: the resumed session, opened by the caller."""
    from mission.plan import build_plan

    cfg = load_effective_config(options, session=session)  # all validated before anything
    csv_text, model_text = _side_texts(cfg, session or options.resume)
    plan = build_plan(cfg, csv_text=csv_text, model_text=model_text)
    if options.record:  # room for a trial (gcs.engine.records) before anything starts
        _check_storage(options, cfg, plan.grid)
    return plan


def with_endpoints(plan, overrides: dict[str, dict[str, Any]]):
    """`plan` pointed at the embedded simulator's endpoints (`SimEndpoints.config_overrides`,
    {table: {key: value}} of [vehicle] and [mocap]): those keys replaced, nothing else read
    or rebuilt."""
    cfg = plan.cfg
    tables = {
        table: replace(getattr(cfg, table), **{
            k: tuple(v) if isinstance(v, list) else v for k, v in values.items()
        })
        for table, values in overrides.items()
    }  # fmt: skip
    return plan.with_config(replace(cfg, **tables))


@contextlib.asynccontextmanager
async def open_campaign(options: FlyOptions, plan=None) -> AsyncIterator[Campaign]:
    """A validated, connected-to-nothing-yet campaign; shut down and cleaned up on exit (the
    vehicle landed, the simulator stopped). `plan`: the one `build_fly_plan(options)` made,
    when the caller needed it first."""
    from gcs.session import Session
    from mission.config import config_to_dict

    plan = build_fly_plan(options) if plan is None else plan
    cfg = plan.cfg
    # a resumed session is checked against the plan once, by the campaign, before anything starts
    resumed = Session.open(options.resume) if options.resume and options.record else None
    campaign = Campaign(
        plan, session=resumed, n_trials=options.trials,
        land_between_trials=options.land_between_trials,
    )  # fmt: skip
    sim = None
    try:
        if options.sim and cfg.mocap.source == "motioncapture":
            from mission.config import ConfigError

            raise ConfigError(
                "mocap.source", "--sim serves mocap over Zenoh or ROS 2 DDS, not motioncapture"
            )
        if options.sitl:
            sim = _sitl_process(options, cfg)
            endpoints = await sim.start()
            campaign.set_plan(with_endpoints(plan, endpoints.config_overrides()))
        elif options.sim:
            sim = SimProcess(
                config_to_dict(cfg)["sim"], faults=options.sim_faults, log_path=options.sim_log,
                mocap_key=cfg.mocap.key,
                dds_topic=cfg.mocap.topic if cfg.mocap.source == "ros2" else None,
            )  # fmt: skip
            endpoints = await sim.start()
            campaign.set_plan(with_endpoints(plan, endpoints.config_overrides()))
        session = resumed
        if options.record and session is None:
            session = campaign.session = _open_session(options, campaign.cfg, plan.model_text)
        campaign.sim = sim
        if session is not None and options.resume:
            campaign.events.emit(
                "campaign",
                f"resuming {session.path}: {len(campaign.results)} trial(s) done, "
                f"next j={campaign.next_j}",
            )
        live = _start_live(campaign)
        try:
            yield campaign
        finally:
            try:
                await campaign.shutdown()
            finally:
                if live is not None:
                    live.stop()
    finally:
        if sim is not None:
            await sim.stop()


def _start_live(campaign):
    """The Foxglove server of `live.foxglove` (``--foxglove``; `gcs.live.server`), started,
    or None when off."""
    if not campaign.cfg.live.foxglove:
        return None
    from gcs.live.server import start_live
    from gcs.px4.gaps import estimate_gaps

    view = start_live(campaign, campaign.cfg.live.foxglove, estimate_gaps)
    url = f"ws://{view.host}:{view.port}"
    campaign.events.emit("campaign", f"Foxglove live view on {url}", foxglove=url)
    return view


def _sitl_process(options: FlyOptions, cfg):
    """The `gcs.sitl.process.SitlProcess` of ``--sitl`` (the [sitl] table; mocap over Zenoh
    only: the bridge publishes ``compact`` poses)."""
    from gcs.sitl.process import SitlProcess
    from mission.config import ConfigError, config_to_dict

    if cfg.mocap.source != "zenoh":
        raise ConfigError("mocap.source", "--sitl serves mocap over Zenoh only")
    return SitlProcess(config_to_dict(cfg)["sitl"], mocap_key=cfg.mocap.key,
                       log_path=options.sim_log)  # fmt: skip


def _open_session(options: FlyOptions, cfg, model_text: str | None):
    from gcs.session import Session
    from mission.config import config_to_toml, without_secrets
    from mission.model_file import default_model, model_to_toml

    if options.resume:
        return Session.open(options.resume)
    root = options.out or cfg.session.root
    model_toml = (
        model_text
        if model_text is not None
        else model_to_toml(default_model(cfg.trajectory.feedforward))
    )
    return Session.create(root, config_to_toml(without_secrets(cfg)), model_toml)
