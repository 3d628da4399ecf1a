"""The live compensator: history buffer -> predictor thread -> trajectory sampled by the control loop."""
