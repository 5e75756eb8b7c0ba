"""Drive cfclient (the official Crazyflie PC client) against `crazyflock sitl` and grab its tabs.

    DISPLAY=:99 .venv/bin/python tools/cfclient_screenshots.py --uri udp://127.0.0.1:19850 --out docs/img

Run by tools/cfclient_screenshots.sh, which starts Xvfb and the SITL server first. cfclient is not
a dependency of crazyflock (`pip install cfclient` into the venv to use this). The script builds
cfclient's own main window (cfclient.ui.main.MainUI) and acts through its widgets, as a user would:
connect, Arm, Take off in the Flight tab, set a parameter and store it as persistent in the
Parameters tab, select cfclient's "PID_tuning/Position" log config in the Plotter and click Forward
while it records, look at the Console, then Land (and, last, open the Lighthouse tab). Each tab is grabbed
with QWidget.grab() (no window manager needed). It prints one line per step (what it saw) and
exits non-zero when a step does not happen within its timeout.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--uri", default="udp://127.0.0.1:19850")
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--tabs", default="flight,params,plotter,console,lighthouse",
                    help="comma-separated subset of flight,params,plotter,console,lighthouse")
    ap.add_argument("--size", default="1480x820", help="window size WxH")
    ap.add_argument("--plot", default="PID_tuning/Position", help="log config the Plotter shows")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    w_px, h_px = (int(v) for v in a.size.lower().split("x"))
    wanted = a.tabs.split(",")

    from PyQt6.QtCore import QTimer
    from PyQt6.QtWidgets import QApplication

    from cfclient.ui.main import MainUI
    from cfclient.utils.ui import UiUtils

    app = QApplication(sys.argv[:1])
    app.setStyle("Fusion")
    win = MainUI()
    app.setFont(UiUtils.FONT)
    win.resize(w_px, h_px)
    win.show()
    win.set_default_theme()
    tabs = win.loaded_tab_toolboxes
    t_start = time.monotonic()
    failed = []

    def say(msg):
        print(f"[{time.monotonic() - t_start:6.1f} s] {msg}", flush=True)

    def show(name):
        tb = tabs[name]
        win._tab_toolbox_show_as_tab(tb)
        win.tab_widget.setCurrentWidget(tb)
        return tb

    def grab(name, fname):
        show(name)
        app.processEvents()
        path = os.path.join(a.out, fname)
        win.grab().save(path, "PNG")
        say(f"saved {path}")

    def wait_until(cond, what, timeout_s, then):
        t0 = time.monotonic()

        def poll():
            try:
                ok = cond()
            except Exception as e:  # a widget not there yet reads as "not yet"
                ok = False
                last = e
            else:
                last = None
            if ok:
                say(f"ok: {what}")
                then()
            elif time.monotonic() - t0 > timeout_s:
                say(f"FAILED: {what} (not within {timeout_s:g} s{'; ' + repr(last) if last else ''})")
                failed.append(what)
                then()
            else:
                QTimer.singleShot(100, poll)
        poll()

    steps = []

    def run_next():
        if steps:
            steps.pop(0)()
        else:
            QTimer.singleShot(200, finish)

    def later(ms):
        return lambda: QTimer.singleShot(ms, run_next)

    cf = win.cf
    flight = tabs["Flight Control"]
    params = tabs["Parameters"]
    plot = tabs["Plotter"]

    def connect():
        say(f"connecting to {a.uri}")
        cf.open_link(a.uri)
        wait_until(lambda: cf.param.is_updated, "connected, all parameters read", 60, run_next)

    def arm():
        wait_until(lambda: flight.armButton.isEnabled() and flight.armButton.text() == "Arm",
                   "Flight tab: Arm button enabled", 10, lambda: (flight.armButton.click(), run_next()))

    def take_off():
        show("Flight Control")
        wait_until(lambda: flight.commanderBox.isEnabled() and flight.commanderTakeOffButton.isEnabled(),
                   "Flight tab: Take off button enabled (positioning deck found)", 10,
                   lambda: (flight.commanderTakeOffButton.click(), run_next()))

    def flying():
        wait_until(lambda: flight._is_flying(), "Flight tab: supervisor reports flying", 10, run_next)

    def set_param():
        show("Parameters")
        model = params.proxyModel
        group = next(model.index(r, 0) for r in range(model.rowCount())
                     if model.index(r, 0).data() == "pid_rate")
        params.paramTree.expand(group)
        item = next(model.index(r, 0, group) for r in range(model.rowCount(group))
                    if model.index(r, 0, group).data() == "roll_kp")
        params.paramTree.setCurrentIndex(item)
        params.paramTree.scrollTo(item)
        params.currentValue.setText("230")
        params.setParamButton.click()
        wait_until(lambda: float(cf.param.get_value("pid_rate.roll_kp")) == 230.0,
                   "Parameters tab: pid_rate.roll_kp written (230)", 5,
                   lambda: wait_until(lambda: params.persistentButton.isVisible(),
                                      "Parameters tab: persistent frame shown", 5, store))

    def store():
        params.persistentButton.click()
        wait_until(lambda: params.storedValue.text() in ("230", "230.0"),
                   "Parameters tab: value stored as persistent", 5, run_next)

    def plotter():
        show("Plotter")
        names = [plot.dataSelector.itemText(k) for k in range(plot.dataSelector.count())]
        say(f"Plotter: log configs offered: {', '.join(names) or 'none'}")
        k = next((k for k, n in enumerate(names) if n.endswith(a.plot)), -1)
        if k < 0:
            say(f"FAILED: Plotter: no log config named {a.plot}")
            failed.append("plotter config")
        plot.dataSelector.setCurrentIndex(k)
        say(f"Plotter: selected {names[k] if k >= 0 else '-'}")

        def forward():
            flight.commanderForwardButton.click()    # a step in x for the plot to show
            say("Flight tab: Forward clicked (while the Plotter records)")
        QTimer.singleShot(1500, forward)
        run_next()

    def land():
        show("Flight Control")
        flight.commanderLandButton.click()
        say("Flight tab: Land clicked")
        wait_until(lambda: not flight._is_flying(), "Flight tab: landed", 15, run_next)

    def finish():
        cf.close_link()
        say("done" + (f", {len(failed)} step(s) failed" if failed else ""))
        app.exit(1 if failed else 0)

    steps += [connect, later(500), arm, later(300), take_off, flying, later(2500)]
    if "flight" in wanted:
        steps.append(lambda: (grab("Flight Control", "cfclient_flight.png"), run_next()))
    if "params" in wanted:
        steps += [set_param, later(300), lambda: (grab("Parameters", "cfclient_params.png"), run_next())]
    if "plotter" in wanted:
        steps += [plotter, later(4000), lambda: (grab("Plotter", "cfclient_plotter.png"), run_next())]
    if "console" in wanted:
        steps.append(lambda: (grab("Console", "cfclient_console.png"), run_next()))
    steps += [land, later(500)]
    if "lighthouse" in wanted:
        steps += [lambda: (show("Lighthouse Positioning"), run_next()), later(3000),
                  lambda: (grab("Lighthouse Positioning", "cfclient_lighthouse.png"), run_next())]
    QTimer.singleShot(500, run_next)
    return app.exec()


if __name__ == "__main__":
    sys.exit(main())
