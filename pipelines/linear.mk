# Linear benchmarks with a known truth (issue: SPC pipeline on linear benchmarks).
LINEAR_SEEDS ?= 0 1 2
$(eval $(call EXPERIMENT,linear-biased,$(LINEAR_SEEDS)))
$(eval $(call EXPERIMENT,linear-lag,$(LINEAR_SEEDS)))
