# The Kinetix pilot (issue 16; RTC's main benchmark): benchmarks/results/kinetix.json.
#
#   python benchmarks/kinetix_pilot.py speed|scout|expert|policy ...   # measurements -> runs/kinetix_pilot/figures.json
#   remac-ft study report kinetix                                    # the results file from them
#
# A figures stage: its jobs are measurements made by their own commands (the simulator and PPO
# speed, the untrained-policy scout, an expert's curve and held-out solve rate, a flow policy's
# evaluation cells), recorded one by one in runs/kinetix_pilot/figures.json. The report keeps
# the committed file's sections unless a fresh figure has the same key (runs/ is empty on a new
# machine) and rebuilds the rows from them (remac_ft/studies/figures.py).
note: the Kinetix pilot (issue 16)
stages:
  pilot:
    figures: runs/kinetix_pilot/figures.json
    file: kinetix.json
    command: remac-ft study report kinetix
    note: "pilot on a 2-core CPU (load averages recorded). Flow/REMAC rows exist only for levels whose experts qualified (solve rate >= 0.65); see docs/results/kinetix.md"
