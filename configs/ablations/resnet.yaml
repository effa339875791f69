# The paper's Appendix E, first ablation: a ResNet encoder in place of the CNN (MinAtar's form:
# conv 16-3x3 padded + 2 residual blocks; 1.47x minatar_cnn's parameters). The paper: "comparable".
model:
  kind: minatar_resnet
