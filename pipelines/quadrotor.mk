# The paper's experiment: wind-disturbed quadrotor tracking (issue: quadrotor with Clarabel MPC).
QUADROTOR_SEEDS ?= 0 1 2
$(eval $(call EXPERIMENT,quadrotor,$(QUADROTOR_SEEDS)))
