# Linear benchmarks with a known truth (issue: SPC pipeline on linear benchmarks).
LINEAR_SEEDS ?= 0 1 2 3 4 5 6 7 8 9
# ten short seeds: each stage runs once for all of them (one Python start-up per stage, not ten)
$(eval $(call BATCHED_EXPERIMENT,linear-biased,$(LINEAR_SEEDS)))
$(eval $(call BATCHED_EXPERIMENT,linear-lag,$(LINEAR_SEEDS)))
