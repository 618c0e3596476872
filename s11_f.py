import sys; sys.path.insert(0, "/work/notes")
from s10_phys import run_all
for w in (1e-4, 1e-5):
    run_all(f"split_{w}", {"grf_split_prior_weight": w})
