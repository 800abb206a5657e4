# The standard environments as plants (issue: Gymnasium plants): Pendulum-v1 held upright, and MuJoCo's cart-pole
# (InvertedPendulum-v5); both need the optional extra gym, which the dev extra (make's venv) includes.
GYM_SEEDS ?= 0 1 2 3 4
$(eval $(call EXPERIMENT,gym-pendulum,$(GYM_SEEDS)))
$(eval $(call EXPERIMENT,gym-cartpole,$(GYM_SEEDS)))
