# %% [markdown]
# # dsph-post in a notebook
#
# Open the bundled sample run, analyse one part and plot it with matplotlib. Each `# %%`
# is a cell (Jupyter's "py:percent" format: VS Code and JupyterLab with jupytext open it as
# a notebook). Run from the project's root folder; `tests/test_docs_examples.py` runs it.

# %%
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import dsph_post as dp

run = dp.open_run("sample_data/CaseSloshing_out")
run  # the `dsph-post info` text: constants, series, parts and warnings

# %% [markdown]
# One part, as numpy arrays and as a DataFrame indexed by Idp (constants in `attrs`).

# %%
part = run.frame(3)
particles = part.to_pandas()
print(part)
print(particles[["Pos.x", "Pos.z", "Rhop", "Press"]].describe())
print("h =", particles.attrs["constants"].h, "m")

# %% [markdown]
# Analyse it: discontinuities and coherent vorticity (every stage they need runs). Options
# are the settings file's sections, one keyword per section.

# %%
res = dp.analyse(part, stages=["discontinuities", "coherent"], discontinuities={"q": 0.025})
print(res)
print(f"{res.stats['pct_disc']:.1f} % flagged, {res.stats['pct_coherent']:.1f} % coherent")
table = res.to_pandas(inputs=True)
fluid = table[table["Type"] == 3]

# %% [markdown]
# The fluid coloured by its number of discontinuities, the coherent particles outlined.

# %%
fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 3.4), sharex=True, constrained_layout=True)
dots = ax1.scatter(fluid["Pos.x"], fluid["Pos.z"], c=fluid["disc_count"], s=2, cmap="viridis")
fig.colorbar(dots, ax=ax1, label="disc_count")
ax1.set_title(f"part {part.number:04d}, t = {part.time:.3f} s")
coherent = fluid["coherent"].to_numpy().astype(bool)
ax2.scatter(fluid["Pos.x"], fluid["Pos.z"], c="0.85", s=4)
ax2.scatter(fluid["Pos.x"][coherent], fluid["Pos.z"][coherent], c="C3", s=4, label="coherent")
ax2.legend(loc="upper right")
for ax in (ax1, ax2):
    ax.set_aspect("equal")
    ax.set_ylabel("z [m]")
ax2.set_xlabel("x [m]")
Path("out").mkdir(exist_ok=True)  # out/ holds what the project's examples write
fig.savefig("out/notebook_part3.png", dpi=100)
assert np.isfinite(fluid["disc_count"]).all()
