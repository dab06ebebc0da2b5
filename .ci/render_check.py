"""Open the built documentation in headless Chromium and check that it renders.

Usage (after the Sphinx build; Debian's ``chromium`` package)::

    python .ci/render_check.py docs/_build/html [--screenshots DIR]

The pages are served on 127.0.0.1 (a free port) for the time of the check.
For each page below, Chromium takes a screenshot and dumps the DOM after its
scripts ran. A page passes when

- the screenshot is not blank: at least 2 % of its pixels are not white,
  and some are coloured (the theme's styles were applied);
- the DOM holds the page's title text and what the page is for: the API
  page its function's signature, the theory page typeset equations
  (MathJax's output elements, so MathJax loaded from the site itself), the
  notebook page its stored figures.

Exit status 0 when every page passes; the screenshots are kept in
``--screenshots`` (default: a temporary folder, printed).
"""

import argparse
import contextlib
import functools
import http.server
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

#: (page, texts its DOM must contain, minimum count of <img> elements).
PAGES = (
    ("index.html", ("<title>avsat", "<h1>avsat", "Theory", "API reference"), 0),
    ("generated/avsat.oscillation_candidates.html",
     ("oscillation_candidates", "Parameters", "Returns"), 0),
    ("theory.html", ("Theory", 'class="MathJax'), 0),
    ("notebooks/01_describing_functions.html", ("describing",), 1),
)

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
    "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--hide-scrollbars",
)
#: Time that Chromium gives the page's scripts (MathJax) before it dumps [ms].
SCRIPT_BUDGET_MS = 15000
WINDOW = "1280,1600"


def chromium_executable():
    """Path of Debian's Chromium, or None."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _run_chromium(executable, url, *extra):
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [executable, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
             f"--window-size={WINDOW}", f"--virtual-time-budget={SCRIPT_BUDGET_MS}",
             *extra, url],
            capture_output=True, text=True, timeout=120, check=True)


def screenshot_problems(png):
    """Why a screenshot looks blank, as sentences (empty when it does not).

    Parameters
    ----------
    png : path-like
        The screenshot.
    """
    import matplotlib.image

    pixels = matplotlib.image.imread(png)[..., :3]
    if pixels.dtype.kind != "f":
        pixels = pixels / 255.0
    problems = []
    not_white = (pixels < 0.92).any(axis=-1).mean()
    if not_white < 0.02:
        problems.append(f"only {not_white:.2%} of the pixels are not white")
    coloured = (pixels.max(axis=-1) - pixels.min(axis=-1) > 0.25).mean()
    if coloured < 1e-4:
        problems.append("no coloured pixels: the theme's styles were not applied")
    return problems


def dom_problems(dom, texts, min_images):
    """What the DOM of a page lacks, as sentences (empty when nothing)."""
    problems = [f"the page does not contain {text!r}" for text in texts
                if text not in dom]
    images = dom.count("<img")
    if images < min_images:
        problems.append(f"{images} images, expected at least {min_images}")
    return problems


@contextlib.contextmanager
def _served(html_dir):
    """Serve `html_dir` on a free port of 127.0.0.1, as a reader's browser sees a
    site (file:// pages may not load web fonts); yields the base URL."""

    class QuietHandler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

    handler = functools.partial(QuietHandler, directory=str(html_dir))
    with http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        try:
            yield f"http://127.0.0.1:{server.server_address[1]}/"
        finally:
            server.shutdown()


def check(html_dir, screenshots):
    """Check every page of `PAGES`; return the list of problems."""
    executable = chromium_executable()
    if executable is None:
        return ["chromium is not installed (apt-get install chromium)"]
    with _served(Path(html_dir).resolve()) as base:
        return _check_pages(executable, Path(html_dir), base, Path(screenshots))


def _check_pages(executable, html_dir, base, screenshots):
    problems = []
    for page, texts, min_images in PAGES:
        if not (html_dir / page).is_file():
            problems.append(f"{page}: not built")
            continue
        png = screenshots / (page.replace("/", "_").removesuffix(".html") + ".png")
        _run_chromium(executable, base + page, f"--screenshot={png}")
        dom = _run_chromium(executable, base + page, "--dump-dom").stdout
        found = screenshot_problems(png) + dom_problems(dom, texts, min_images)
        problems += [f"{page}: {problem}" for problem in found]
        print(f"{page}: {'ok' if not found else 'FAILED'} ({png})")
    return problems


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("html_dir", type=Path)
    parser.add_argument("--screenshots", type=Path, default=None)
    args = parser.parse_args(argv)
    screenshots = args.screenshots or Path(tempfile.mkdtemp(prefix="avsat-docs-"))
    screenshots.mkdir(parents=True, exist_ok=True)
    problems = check(args.html_dir, screenshots)
    for problem in problems:
        print(problem, file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
