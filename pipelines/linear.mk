# Linear benchmarks with a known truth (issue: SPC pipeline on linear benchmarks).
LINEAR_SEEDS ?= 0 1 2 3 4 5 6 7 8 9
# ten short seeds in two groups of five: each stage runs once per group (one Python start-up per group,
# not per seed), and two groups pack onto the two cores beside the quadrotor's seeds
LINEAR_GROUPS := $(wordlist 1,5,$(LINEAR_SEEDS))|$(wordlist 6,$(words $(LINEAR_SEEDS)),$(LINEAR_SEEDS))
define LINEAR_EXPERIMENT
$(foreach group,$(subst |, ,$(subst $(space),+,$(LINEAR_GROUPS))),$(if $(group),$(eval $(call STAGE_RULES,$(1),$(subst +,$(space),$(group))))))
$(eval $(call REPORT_RULE,$(1),$(LINEAR_SEEDS)))
endef
$(eval $(call LINEAR_EXPERIMENT,linear-biased))
$(eval $(call LINEAR_EXPERIMENT,linear-lag))
