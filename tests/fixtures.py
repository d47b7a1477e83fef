"""Where the tests' small copies of committed runs live: config.yaml, commit.txt and, where a
test acts, policy.pt of a few runs under results/runs, so that no test reads the results tree
for a fixture (tests of the committed results themselves still read it)."""

from pathlib import Path

# DynArmEnv1-sac-improved-s0: the first paper-reading run (commit 344d5b1);
# DynArmEnv1-sac-improved-s7: exported before compile and the ensemble networks (c71c76a);
# DynArmEnv1-sac-traditional-s0: the paper reading at every default;
# DynArmEnv1-reachable-sac-improved-s0: the reachable reading (config only).
FIXTURE_RUNS = Path(__file__).resolve().parent / "data" / "runs"
