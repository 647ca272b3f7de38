"""Plants other than Pinocchio's ABA, driven through the step API (MuJoCo)."""
