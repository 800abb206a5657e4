# Stage rules shared by every experiment: each stage is a file target whose
# prerequisites are its inputs (and the config). Stages also skip themselves
# when their manifest says they are up to date, so a rerun is cheap.
#
#   $(eval $(call EXPERIMENT,<name>,<seeds>))   defines the per-seed chain and
#   reports/<name>/results.md, and appends the latter to REPORTS.

comma := ,
empty :=
space := $(empty) $(empty)

# $(1) experiment, $(2) seed
define SEED_RULES
$(DATA)/$(1)/seed-$(2)/collect/trajectories.parquet: configs/$(1).yaml $(STAMP) $(SOURCES)
	$(SPC) collect --config configs/$(1).yaml --seed $(2)
$(DATA)/$(1)/seed-$(2)/identify/model.npz: $(DATA)/$(1)/seed-$(2)/collect/trajectories.parquet configs/$(1).yaml
	$(SPC) identify --config configs/$(1).yaml --seed $(2)
$(DATA)/$(1)/seed-$(2)/scenarios/scenarios.npz: $(DATA)/$(1)/seed-$(2)/identify/model.npz configs/$(1).yaml
	$(SPC) build-scenarios --config configs/$(1).yaml --seed $(2)
$(DATA)/$(1)/seed-$(2)/refine/.stamp: $(DATA)/$(1)/seed-$(2)/scenarios/scenarios.npz configs/$(1).yaml
	$(SPC) refine --config configs/$(1).yaml --seed $(2) && touch $$@
$(DATA)/$(1)/seed-$(2)/evaluate/.stamp: $(DATA)/$(1)/seed-$(2)/refine/.stamp configs/$(1).yaml
	$(SPC) evaluate --config configs/$(1).yaml --seed $(2) && touch $$@
endef

# $(1) experiment, $(2) space-separated seeds
define EXPERIMENT
$(foreach s,$(2),$(eval $(call SEED_RULES,$(1),$(s))))
reports/$(1)/results.md: $(foreach s,$(2),$(DATA)/$(1)/seed-$(s)/evaluate/.stamp) $(SOURCES)
	$(SPC) report --config configs/$(1).yaml --seeds $(subst $(space),$(comma),$(strip $(2)))
REPORTS += reports/$(1)/results.md
endef
