"""Sphinx configuration of fesknee's documentation: ``sphinx-build -W -b html docs docs/_build/html``."""

from importlib.metadata import version as _version

project = "fesknee"
author = "the fesknee developers"
release = _version("fesknee")
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "jupyter_execute", "examples/*/build", "**.ipynb_checkpoints"]  # jupyter_execute: myst-nb's executed copies
root_doc = "index"

autosummary_generate = True
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc writes the types from the docstrings
numpydoc_show_class_members = False
numpydoc_validation_checks = {"GL08"}  # every public object has a docstring
# numpydoc cannot find the definition line of a package whose __init__ has no def or class (StopIteration)
numpydoc_validation_exclude = {
    r"^fesknee(\.(control|identification|lab|model|safety|simulation|studies))?$",
    # documented by a string under the assignment, which autodoc shows and numpydoc's check cannot see
    r"\.(DAQP_SETTINGS|OSQP_SETTINGS|DEVICE_LIMITS)$",
    r"\.StudyOutput\.run$",
}

myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
nb_execution_mode = "force"  # the tutorial is stored without outputs and rendered by running it
nb_execution_timeout = 600
nb_execution_raise_on_error = True

html_theme = "pydata_sphinx_theme" if __import__("importlib").util.find_spec("pydata_sphinx_theme") else "alabaster"
html_title = f"fesknee {release}"
html_static_path: list[str] = []
suppress_warnings = ["myst.header"]

# Docstrings write absolute values as in the chapter, |u|, |ω|, |R(z)|: for reStructuredText those are
# substitution references. Escape such bars in running text (not in table rows) before numpydoc and
# docutils read the docstring, so the terminal's help and the site show the same text.
_ABS = __import__("re").compile(r"(?<![\\|`\w])\|(?=[^\s|])([^|`\n]*?[^\s|\\])\|(?![|\w`])")


def _escape_abs(app, what, name, obj, options, lines):
    for i, line in enumerate(lines):
        s = line.strip()
        if s.startswith(("| ", "+-", "+=")) or (s.startswith("|") and s.endswith("|") and " | " in s):
            continue  # a grid table's row or a line block
        lines[i] = _ABS.sub(r"\\|\1\\|", line)


def setup(app):
    app.connect("autodoc-process-docstring", _escape_abs, priority=100)  # before numpydoc (500)
