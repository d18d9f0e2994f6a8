# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Reproducing thesis chapter IV
#
# Runs the thesis gains of ADRC, SMC and ESO-based SMC in the four scenarios of chapter IV
# (free motion, unexpected wall, impedance variation, leak) and the T_s sweep, writes the
# comparison report, and shows the main numbers and figures. Everything is computed by
# `pneumodel`; this notebook only configures and displays.
#
# Set `PNEUMODEL_FAST=1` to skip the T_s sweep (the test suite does).

# %%
import csv
import os
from pathlib import Path

from pneumodel.report.compare import SWEEP_SAMPLE_TIMES, thesis_gain_set
from pneumodel.report.comparison import write_comparison

FAST = os.environ.get("PNEUMODEL_FAST") == "1"
OUT = Path(os.environ.get("PNEUMODEL_NOTEBOOK_OUT", "../runs/notebook"))
SWEEP = () if FAST else SWEEP_SAMPLE_TIMES

# %% [markdown]
# ## Run the comparison
# Twelve closed-loop runs (3 controllers x 4 scenarios, 0.6 s at T_s = 1 us each) on all cores,
# plus the T_s sweep.

# %%
paths = write_comparison([thesis_gain_set()], OUT, sweep_times=SWEEP,
                         command="notebooks/01_reproduce_thesis")
print(f"report: {paths['report']}")

# %% [markdown]
# ## The numbers
# Chamber-1 valve excitations and mean position error (thesis: ADRC 833 / ESO-SMC 910 /
# SMC 40 905 excitations in free motion; SSE 4.2e-9 / 2.5e-8 / -1.7e-7 m).

# %%
with open(paths["table"]) as fh:
    rows = list(csv.DictReader(fh))
print(f"{'scenario':20s} {'controller':10s} {'ch.1 exc.':>10s} {'SSE [m]':>10s} {'IAE [m s]':>10s}")
for r in rows:
    print(f"{r['scenario']:20s} {r['controller']:10s} {int(r['chamber1_excitations']):10d} "
          f"{float(r['sse_position_m']):10.2e} {float(r['iae_position_m_s']):10.3e}")

# %% [markdown]
# ## The claims of chapter IV

# %%
report = Path(paths["report"]).read_text()
claims = report.split("## Claims of chapter IV")[1].split("## Metrics")[0]
print(claims.strip())

# %% [markdown]
# ## Figures
# Position in free motion (thesis Fig. 22) and the T_s sweep that explains the switch counts.

# %%
try:
    from IPython.display import Image, display
except ImportError:  # run as a plain script
    display = None
for key in ("fig22_position", "fig26_valves", "fig_ts_sweep"):
    if key in paths:
        if display is not None:
            display(Image(filename=str(paths[key])))
        else:
            print(f"figure: {paths[key]}")
