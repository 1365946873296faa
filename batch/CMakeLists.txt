# SPDX-License-Identifier: GPL-3.0-or-later
# lithoscan::batch (issue 26): job files that name many inputs and one processing command, run as tasks
# locally (-j N) or as a Slurm array job and a merge job; docs/batch.md.
lithoscan_module(batch
  SOURCES src/job.cpp src/tasks.cpp src/slurm.cpp
  PUBLIC_DEPS lithoscan::core
  PRIVATE_DEPS nlohmann_json::nlohmann_json)
