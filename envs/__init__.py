# Data package: Moving AI maps and scenarios shipped as iql_torch._envs (see README.md).
