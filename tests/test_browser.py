"""Notebook 00 in a real JupyterLab, driven by headless Chromium: the notebook opens, its task browser
runs on a live kernel, and moving the browser's slider redraws the task's image.

Chromium is driven over the DevTools protocol with websocket-client (a dependency of jupyter_server),
not chromedriver + selenium: nothing here can download a browser or a driver at run time. Every wait
has a deadline, so a hang fails the test instead of blocking CI. The servers run on a copy of the
notebook in a temporary folder, with Jupyter's and Chromium's configuration and state there too."""
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from pathlib import Path

import pytest

websocket = pytest.importorskip("websocket", reason="websocket-client is missing: pip install -r environment.txt")

REPO = Path(__file__).resolve().parents[1]
NOTEBOOK = REPO / "notebooks" / "00_environments.ipynb"
# The cells the task browser needs, each found by a line of its source: parameters, imports, the browser.
CELLS = ('scale = "ci"', "from hip_lite.report import visualize", "visualize.task_browser(")
START_S = 60        # for JupyterLab's server, or Chromium, to come up
STEP_S = 120        # for any one thing in the page: the notebook to load, the cells to run, the redraw
# Console errors JupyterLab logs on its own in this setup, each matched by a substring and saying why it is
# harmless; with JupyterLab 4.6.7 and Chromium 150 there are none.
CONSOLE_ALLOWLIST: dict[str, str] = {}


def chromium_binary() -> str | None:
    return next(filter(None, map(shutil.which, ("chromium", "chromium-browser", "google-chrome"))), None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(check, what: str, timeout: float, every: float = 0.25):
    """`check()`'s first truthy value; a TimeoutError naming `what` after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(every)
    raise TimeoutError(f"{what}: not within {timeout:.0f} s")


def descendants(pid: int) -> list[int]:
    """Every process below `pid` (from /proc), so that one that started its own session (a Jupyter
    kernel does) is stopped with its parent."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        found += kids
        todo += kids
    return found


def alive(pid: int) -> bool:
    """Running, not a zombie waiting to be reaped (a container's PID 1 may never reap one)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def signal_tree(proc: subprocess.Popen, pids: list[int], sig: int):
    for kill, pid in [(os.killpg, proc.pid)] + [(os.kill, p) for p in pids]:
        try:
            kill(pid, sig)
        except ProcessLookupError:
            pass


def stop(proc: subprocess.Popen):
    """SIGTERM to the process's group and every descendant (a Jupyter kernel runs in a session of its
    own), SIGKILL to whatever still runs 10 s later."""
    tree = descendants(proc.pid)
    signal_tree(proc, tree, signal.SIGTERM)
    try:
        wait_until(lambda: proc.poll() is not None and not any(map(alive, tree)), "processes to stop", 10)
    except TimeoutError:
        signal_tree(proc, tree, signal.SIGKILL)
        proc.wait(timeout=10)


def start(cmd: list[str], log: Path, env: dict | None = None) -> subprocess.Popen:
    """`cmd` in its own session (so `stop` reaches its whole group), output to `log`."""
    with open(log, "wb") as out:
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, start_new_session=True)


class Lab:
    """A JupyterLab server on 127.0.0.1 serving `root`, with its configuration, data, runtime and
    settings folders under `home` (never ~/.jupyter)."""

    def __init__(self, root: Path, home: Path):
        self.port, self.token = free_port(), uuid.uuid4().hex
        env = dict(os.environ, JUPYTER_CONFIG_DIR=str(home / "config"), JUPYTER_DATA_DIR=str(home / "data"),
                   JUPYTER_RUNTIME_DIR=str(home / "runtime"), JUPYTERLAB_SETTINGS_DIR=str(home / "settings"),
                   JUPYTERLAB_WORKSPACES_DIR=str(home / "workspaces"), IPYTHONDIR=str(home / "ipython"),
                   HIP_LITE_CACHE=str(home / "cache"), HIP_LITE_RUNS=str(home / "runs"),
                   HIP_LITE_WEIGHTS=str(home / "weights"))
        write_lab_settings(home / "settings")
        self.log = home / "jupyter.log"
        self.proc = start([sys.executable, "-m", "jupyter", "lab", "--no-browser", "--ServerApp.ip=127.0.0.1",
                           f"--ServerApp.port={self.port}", "--ServerApp.port_retries=0",
                           f"--IdentityProvider.token={self.token}", f"--ServerApp.root_dir={root}",
                           "--ServerApp.allow_root=True",   # CI containers run as root
                           # offline: no news feed, no check for a newer JupyterLab, no PyPI extension manager
                           "--LabApp.news_url=", "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate",
                           "--LabApp.extension_manager=readonly"],
                          self.log, env)

    def url(self, path: str) -> str:
        return f"http://127.0.0.1:{self.port}/{path}?token={self.token}"

    def get(self, path: str):
        """The server's JSON reply to GET `path`, None while it does not answer."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"jupyter lab exited ({self.proc.returncode}):\n{self.log.read_text()[-3000:]}")
        try:
            with urllib.request.urlopen(self.url(path), timeout=5) as reply:
                return json.load(reply)
        except OSError:
            return None

    def kernel_connected(self) -> bool:
        """Whether a kernel is idle with the page connected to it. Not the page's kernel indicator: it
        reads "idle" before there is a kernel, and a cell run then asks for one in a dialog."""
        return any(k["execution_state"] == "idle" and k["connections"] > 0 for k in self.get("api/kernels") or [])


def write_lab_settings(folder: Path):
    """Every cell in the DOM (no windowing), and no notification asking to fetch news."""
    settings = {"notebook-extension/tracker": {"windowingMode": "none"},
                "apputils-extension/notification": {"checkForUpdates": False, "fetchNews": "false"}}
    for name, values in settings.items():
        path = folder / "@jupyterlab" / f"{name}.jupyterlab-settings"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(values))


class Page:
    """One Chromium tab over the DevTools protocol: calls wait for their reply, and the events that
    arrive meanwhile are kept (`console_errors` reads them)."""

    def __init__(self, ws_url: str):
        self.ws = websocket.create_connection(ws_url, timeout=STEP_S, suppress_origin=True)
        self.last_id, self.events = 0, []
        for domain in ("Runtime", "Log", "Page"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params) -> dict:
        self.last_id += 1
        self.ws.send(json.dumps({"id": self.last_id, "method": method, "params": params}))
        while True:
            message = json.loads(self.ws.recv())
            if message.get("id") == self.last_id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message["result"]
            self.events.append(message)

    def js(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression!r}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_js(self, expression: str, what: str, timeout: float = STEP_S):
        return wait_until(lambda: self.js(expression), what, timeout)

    def click(self, selector: str):
        """A real mouse click at the middle of the first element matching `selector`."""
        box = self.js(f"(() => {{ const e = document.querySelector({json.dumps(selector)});"
                      "e.scrollIntoView({block: 'center'}); const r = e.getBoundingClientRect();"
                      "return [r.x + r.width / 2, r.y + r.height / 2]; })()")
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)

    def press(self, key: str, code: int, shift: bool = False):
        """A key press (keydown, keyup) as the keyboard would send it to the focused element."""
        for kind in ("rawKeyDown", "keyUp"):
            self.call("Input.dispatchKeyEvent", type=kind, key=key, code=key, windowsVirtualKeyCode=code,
                      modifiers=8 if shift else 0)

    def console_errors(self) -> list[str]:
        """Console errors, uncaught exceptions and browser log errors (failed loads among them)."""
        errors = []
        for event in self.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.consoleAPICalled" and params["type"] in ("error", "assert"):
                errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params["args"]))
            elif method == "Runtime.exceptionThrown":
                details = params["exceptionDetails"]
                errors.append(details.get("exception", {}).get("description", details["text"]))
            elif method == "Log.entryAdded" and params["entry"]["level"] == "error":
                errors.append(f"{params['entry']['text']} {params['entry'].get('url', '')}".strip())
        return [e for e in errors if not any(allowed in e for allowed in CONSOLE_ALLOWLIST)]


class Chromium:
    """Headless Chromium with a throwaway profile, its DevTools on a port it picks itself."""

    def __init__(self, binary: str, home: Path):
        self.profile, self.log = home / "chromium-profile", home / "chromium.log"
        self.proc = start([binary, "--headless=new", "--remote-debugging-port=0",
                           f"--user-data-dir={self.profile}",
                           "--no-sandbox",      # CI containers run as root, where Chromium's sandbox cannot start
                           "--disable-gpu", "--no-first-run", "--no-default-browser-check",
                           "--disable-background-networking", "--disable-component-update", "--disable-sync",
                           "--window-size=1280,1600", "about:blank"], self.log,
                          # its crash reporter and dconf write under these, not the user's
                          dict(os.environ, HOME=str(home), XDG_CONFIG_HOME=str(home / "xdg-config"),
                               XDG_CACHE_HOME=str(home / "xdg-cache")))

    def devtools_port(self) -> int | None:
        """The port Chromium wrote into its profile once DevTools listen, None before."""
        if self.proc.poll() is not None:
            raise RuntimeError(f"Chromium exited ({self.proc.returncode}):\n{self.log.read_text()[-3000:]}")
        port_file = self.profile / "DevToolsActivePort"
        written = port_file.read_text().split() if port_file.exists() else []
        return int(written[0]) if written else None

    def page(self) -> Page:
        port = wait_until(self.devtools_port, "Chromium's DevTools", START_S)
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as reply:
            tab = next(t for t in json.load(reply) if t["type"] == "page")
        return Page(tab["webSocketDebuggerUrl"])


@pytest.fixture()
def chromium(tmp_path):
    binary = chromium_binary()
    if binary is None:
        pytest.skip("no Chromium to run JupyterLab in: install it with `apt-get install chromium` (Debian)")
    browser = Chromium(binary, tmp_path)
    try:
        yield browser
    finally:
        stop(browser.proc)


@pytest.fixture()
def lab(tmp_path):
    root = tmp_path / "notebooks"
    root.mkdir()
    shutil.copy2(NOTEBOOK, root / NOTEBOOK.name)     # JupyterLab may autosave the copy, never the original
    server = Lab(root, tmp_path)
    try:
        wait_until(lambda: server.get("api/status"), "JupyterLab's server", START_S)
        yield server
    finally:
        stop(server.proc)


def mark_cell(page: Page, source_line: str, name: str) -> str:
    """Tags the code cell whose source holds `source_line` as `name` once its editor shows, and returns a
    selector for it."""
    page.wait_js(f"""(() => {{
        const cell = [...document.querySelectorAll('.jp-CodeCell')]
            .find(c => c.querySelector('.cm-content')?.textContent.includes({json.dumps(source_line)}));
        if (cell) cell.dataset.browserTest = '{name}';
        return !!cell; }})()""", f"a code cell with {source_line!r}")
    return f"[data-browser-test={name}]"


def run_cells(page: Page, source_lines) -> str:
    """Runs the cells holding `source_lines`, in order, as a reader would (click, Shift+Enter), and waits
    for the last to finish; a fresh kernel numbers them 1, 2, ... Returns the last cell's selector."""
    selectors = [mark_cell(page, line, f"cell{i}") for i, line in enumerate(source_lines)]
    for selector in selectors:
        page.click(f"{selector} .jp-InputPrompt")
        page.press("Enter", 13, shift=True)
    prompts = " + ".join(f'document.querySelector("{s} .jp-InputPrompt").innerText.trim()' for s in selectors)
    expected = "".join(f"[{n}]:" for n in range(1, len(selectors) + 1))
    try:
        page.wait_js(f"{prompts} === {json.dumps(expected)}", "the task browser's cells to run")
    except TimeoutError:
        errors = page.js("[...document.querySelectorAll('.jp-OutputArea-output[data-mime-type*=err]')]"
                         ".map(e => e.innerText).join('\\n')")
        raise AssertionError(f"cells did not run; prompts {page.js(prompts)!r}, errors:\n{errors}") from None
    return selectors[-1]


def accept_kernel_dialog(page: Page) -> bool:
    """Takes the default (the notebook's own kernelspec) if JupyterLab asks which kernel to start; False,
    to go on waiting."""
    page.js("""[...document.querySelectorAll('.jp-Dialog')].filter(d => d.innerText.includes('Kernel'))
               .forEach(d => d.querySelector('.jp-mod-accept')?.click())""")
    return False


def image_src(page: Page, cell: str) -> str | None:
    return page.js(f"document.querySelector('{cell} .widget-output img')?.src ?? null")


def slider_value(page: Page, cell: str) -> str:
    return page.js(f"document.querySelector('{cell} .widget-slider .widget-readout').innerText.trim()")


def test_task_browser_slider_redraws_the_task_in_jupyterlab(chromium, lab, capsys):   # chromium first: it may skip
    committed = hashlib.sha256(NOTEBOOK.read_bytes()).hexdigest()
    started = time.monotonic()
    page = chromium.page()
    page.call("Page.navigate", url=lab.url(f"lab/tree/{NOTEBOOK.name}"))
    page.wait_js("document.querySelectorAll('.jp-Notebook .jp-CodeCell').length > 0", "the notebook to open")
    wait_until(lambda: accept_kernel_dialog(page) or lab.kernel_connected(), "the notebook's kernel to start", STEP_S)
    opened = time.monotonic() - started

    cell = run_cells(page, CELLS)
    wait_until(lambda: image_src(page, cell), "the task browser's first image", STEP_S)
    before, value_before = image_src(page, cell), slider_value(page, cell)
    page.js(f"document.querySelector('{cell} .widget-slider .noUi-handle').focus()")
    page.press("ArrowRight", 39)
    after = wait_until(lambda: (src := image_src(page, cell)) and src != before and src,
                       "the image to change after the slider moved", STEP_S)
    value_after = slider_value(page, cell)

    assert value_after != value_before, f"the slider stayed at {value_before}"
    assert after != before
    assert not page.console_errors(), "errors in the browser console:\n" + "\n".join(page.console_errors())
    assert hashlib.sha256(NOTEBOOK.read_bytes()).hexdigest() == committed, "the committed notebook changed"
    with capsys.disabled():
        print(f"\n[browser] notebook 00 opened in JupyterLab in {opened:.0f} s; task browser slider "
              f"{value_before} -> {value_after}: image changed ({time.monotonic() - started:.0f} s in all)")
