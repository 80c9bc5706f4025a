"""Robot checks run on the streaming robot: start one, read its progress (the API's side of
:mod:`server.live.robot.check_run`; one run per robot at a time, kept in the app's memory)."""

from __future__ import annotations

import threading
from typing import Any

from fastapi import HTTPException, status

from server.live.robot.command_client import client_for_app

_lock = threading.Lock()


def _runs(app) -> dict[str, Any]:
    runs = getattr(app.state, "talus_check_runs", None)
    if runs is None:
        runs = app.state.talus_check_runs = {}
    return runs


def ramp_for(store, robot_id: str) -> tuple[float, str]:
    """The ramp slope from the robot's friction: its last check, else the latest profile
    stored on it, else the check's default robot (the thesis's friction)."""
    from estimation.identify.robot_check import default_robot_profile, gravity_of
    from estimation.sim.protocols import robot_check_ramp
    grav = gravity_of(default_robot_profile())
    checks = store.list_robot_checks(robot_id)
    if checks:
        f = checks[-1]["result"]["friction"]
        static = 0.5 * (f["+"]["static_nm"] + f["-"]["static_nm"])
        return robot_check_ramp(static, grav), f"its check {checks[-1]['version']}"
    prof = store.latest_robot_profile(robot_id)
    if prof is not None:
        static = prof["profile"]["friction"]["static_nm"]
        return robot_check_ramp(static, grav), f"profile {prof['id']}"
    return robot_check_ramp(default_robot_profile().friction.static_nm, grav), "the default"


def start_on_robot(app, store, robot_id: str, user) -> dict[str, Any]:
    """Start the check on the robot; its progress (HTTPException 409/422 if it cannot)."""
    from server.live.robot.check_run import CheckRun
    with _lock:
        runs = _runs(app)
        running = runs.get(robot_id)
        live = store.live_session_for_robot(robot_id)
        ramp, why = ramp_for(store, robot_id)
        store.audit(user, "robot_check_start", f"robot:{robot_id}",
                    {"ramp_nm_per_s": ramp, "ramp_from": why,
                     "refused": "recording" if live else "running"
                     if running is not None and running.is_alive() else None})
        if live is not None:
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"robot {robot_id} is recording session "
                                       f"{live['id']}: the robot check moves the robot on its "
                                       "own; end the session first")
        if running is not None and running.is_alive():
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"a robot check already runs on robot {robot_id}")
        client = client_for_app(app)
        if client.session is None:
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail="the service has no Zenoh session: no robot reached")
        run = CheckRun(client.session, client, store, robot_id, ramp, user=user)
        ok, reason = run.start_on_robot()
        if not ok:
            code = 422 if "did not take" not in reason else status.HTTP_409_CONFLICT
            raise HTTPException(code, detail=f"robot {robot_id}: {reason}")
        runs[robot_id] = run
        run.start()
        return run.progress()


def last_run(app, robot_id: str) -> dict[str, Any]:
    run = _runs(app).get(robot_id)
    if run is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            detail=f"no robot check has run on robot {robot_id} since the "
                                   "service started")
    return run.progress()


def refuse_while_checking(app, robot_id: str) -> None:
    """409 while a robot check runs on the robot (no session may start under it)."""
    run = _runs(app).get(robot_id)
    if run is not None and run.is_alive():
        raise HTTPException(status.HTTP_409_CONFLICT,
                            detail=f"the robot check runs on robot {robot_id} (phase "
                                   f"{run.phase}): start the session when it has ended")
