# Stage rules shared by every experiment: each stage is a file target whose
# prerequisites are its inputs (and the config). Stages also skip themselves
# when their manifest says they are up to date, so a rerun is cheap.
#
#   $(eval $(call EXPERIMENT,<name>,<seeds>))   one chain per seed (seeds run in parallel), then
#   reports/<name>/results.md, which is appended to REPORTS.
#   $(eval $(call BATCHED_EXPERIMENT,<name>,<seeds>))   the same files, but each stage runs once
#   for all seeds (`spc <stage> --seeds ...`): for experiments whose stages take less time than
#   starting Python (about a second per process), so the seeds share one start-up per stage.

comma := ,
empty :=
space := $(empty) $(empty)

# $(1) experiment, $(2) seeds, $(3) file under the run directory: that file for every seed
seed_files = $(foreach s,$(2),$(DATA)/$(1)/seed-$(s)/$(3))
seed_list = $(subst $(space),$(comma),$(strip $(1)))

# $(1) experiment, $(2) space-separated seeds: the stage chain for that group of seeds, each stage one
# process for the whole group (grouped targets: one recipe makes every seed's file)
define STAGE_RULES
$(call seed_files,$(1),$(2),collect/trajectories.parquet) &: configs/$(1).yaml $(STAMP) $(SOURCES)
	$(SPC) collect --config configs/$(1).yaml --seeds $(call seed_list,$(2))
$(call seed_files,$(1),$(2),identify/model.npz) &: $(call seed_files,$(1),$(2),collect/trajectories.parquet) configs/$(1).yaml
	$(SPC) identify --config configs/$(1).yaml --seeds $(call seed_list,$(2))
$(call seed_files,$(1),$(2),scenarios/scenarios.npz) &: $(call seed_files,$(1),$(2),identify/model.npz) configs/$(1).yaml
	$(SPC) build-scenarios --config configs/$(1).yaml --seeds $(call seed_list,$(2))
$(call seed_files,$(1),$(2),refine/.stamp) &: $(call seed_files,$(1),$(2),scenarios/scenarios.npz) configs/$(1).yaml
	$(SPC) refine --config configs/$(1).yaml --seeds $(call seed_list,$(2)) && touch $(call seed_files,$(1),$(2),refine/.stamp)
$(call seed_files,$(1),$(2),evaluate/.stamp) &: $(call seed_files,$(1),$(2),refine/.stamp) configs/$(1).yaml
	$(SPC) evaluate --config configs/$(1).yaml --seeds $(call seed_list,$(2)) && touch $(call seed_files,$(1),$(2),evaluate/.stamp)
endef

# $(1) experiment, $(2) space-separated seeds
define REPORT_RULE
reports/$(1)/results.md: $(call seed_files,$(1),$(2),evaluate/.stamp) $(SOURCES)
	$(SPC) report --config configs/$(1).yaml --seeds $(call seed_list,$(2)) --out reports/$(1) --index
REPORTS += reports/$(1)/results.md
endef

# $(1) experiment, $(2) space-separated seeds
define EXPERIMENT
$(foreach s,$(2),$(eval $(call STAGE_RULES,$(1),$(s))))
$(eval $(call REPORT_RULE,$(1),$(2)))
endef

define BATCHED_EXPERIMENT
$(eval $(call STAGE_RULES,$(1),$(2)))
$(eval $(call REPORT_RULE,$(1),$(2)))
endef
