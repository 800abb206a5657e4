# Linear benchmarks with a known truth (issue: SPC pipeline on linear benchmarks).
LINEAR_SEEDS ?= 0 1 2 3 4 5 6 7 8 9
$(eval $(call EXPERIMENT,linear-biased,$(LINEAR_SEEDS)))
$(eval $(call EXPERIMENT,linear-lag,$(LINEAR_SEEDS)))
