# The paper's experiment: wind-disturbed quadrotor tracking (issue: quadrotor with Clarabel MPC), in our
# setting (configs/quadrotor.yaml) and under the paper's own conditions (configs/quadrotor-paper.yaml).
QUADROTOR_SEEDS ?= 0 1 2
$(eval $(call EXPERIMENT,quadrotor,$(QUADROTOR_SEEDS)))
$(eval $(call EXPERIMENT,quadrotor-paper,$(QUADROTOR_SEEDS)))
