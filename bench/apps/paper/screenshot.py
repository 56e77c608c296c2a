"""A screenshot of the report page with headless Chromium (issue 15's proof).

``python -m bench.apps.paper.screenshot [INDEX.html] [OUT.png] [--height PX]``
(defaults: out/paper/index.html, out/paper/screenshot.png, 4000 px).  Needs
``chromium`` (Debian: ``apt-get install chromium``) or ``google-chrome`` on PATH.
"""
import argparse
import shutil
import subprocess
import sys
from pathlib import Path

__all__ = ["find_browser", "screenshot"]

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def find_browser() -> object:
    """The first headless-capable browser on PATH, or None."""
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    return None


def screenshot(index, png, width=1300, height=4000, timeout=120.0) -> object:
    """Render ``index`` (an HTML file) into ``png``; returns the PNG path.

    Raises RuntimeError naming the browsers looked for when none is found,
    or with the browser's message when it fails.

    Parameters
    ----------
    index : path
        The HTML file.
    png : path
        The PNG to write.
    width : int
        Window width, px.
    height : int
        Window height, px.
    timeout : float
        Seconds before the browser is given up.
    """
    browser = find_browser()
    if browser is None:
        raise RuntimeError(f"no headless browser on PATH (looked for {', '.join(BROWSERS)}; "
                           f"Debian: apt-get install chromium)")
    index, png = Path(index).resolve(), Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    r = subprocess.run([browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        f"--window-size={int(width)},{int(height)}", f"--screenshot={png}",
                        index.as_uri()], capture_output=True, text=True, timeout=timeout)
    if r.returncode != 0 or not png.is_file():
        raise RuntimeError(f"{browser} failed ({r.returncode}): {r.stderr.strip()[-300:]}")
    return png


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("index", nargs="?", default="out/paper/index.html")
    p.add_argument("png", nargs="?", default=None)
    p.add_argument("--height", type=int, default=4000)
    a = p.parse_args(argv)
    png = a.png or str(Path(a.index).with_name("screenshot.png"))
    try:
        print(screenshot(a.index, png, height=a.height))
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
