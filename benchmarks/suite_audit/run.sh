#!/bin/bash
# Plant each bug of this folder on the tree in turn, run the tests that catch it, revert (git checkout mhekf_jax).
# Run from anywhere: bash benchmarks/suite_audit/run.sh   (about 5 minutes on 2 cores)
cd "$(dirname "$0")/../.."
if [ -n "$(git status --porcelain mhekf_jax)" ]; then
  echo "mhekf_jax/ has uncommitted changes: commit or stash them first (each bug is reverted with git checkout)"; exit 2
fi
declare -A T
T[B01]="tests/core/test_filter.py::test_max_misses_resets_then_births_again"
T[B02]="tests/core/test_filter.py::test_weights_sum_to_one_on_tracking_frames"
T[B03]="tests/core/test_gaussian.py tests/core/test_blocks.py"
T[B04]="tests/core/test_context.py::TestInFilter::test_crossing_look_alike"
T[B05]="tests/core/test_nscan.py::test_n_scan_matches_reference tests/core/test_context.py::TestSteps"
T[B06]="tests/core/test_nscan.py::test_n_scan_matches_reference tests/core/test_context.py::TestSteps"
T[B07]="tests/io/test_track_files.py"
T[B08]="tests/io/test_track_files.py::test_csv_keeps_the_covariance_diagonal"
T[B09]="tests/io/test_detection_files.py"
T[B10]="tests/cli/test_cli.py::test_sweep_runs_through_main"
T[B11]="tests/cli/test_cli.py::test_track_writes_json_with_the_settings_used"
T[B12]="tests/test_reference_context.py::test_jax_context_with_calibrated_defaults tests/core/test_context.py::TestParamsDefaults"
T[B13]="tests/analysis/test_sweep.py::test_single_target_crops_to_the_gt_span"
T[B14]="tests/core/test_gradients.py tests/core/test_reference_agreement.py"
T[B15]="tests/analysis/test_objects.py::test_link_ids_colour_rule_links_lookalikes_and_vetoes_strangers"
T[B16]="tests/core/test_toplevel.py::test_the_light_predicate_picks_the_light_options"
T[B17]="tests/cli/test_cli.py::test_track_video_gives_every_detection_its_colour_and_the_chosen_weight"
T[B18]="tests/core/test_reductions.py"
T[B19]="tests/test_reference_context.py"
T[B20]="tests/test_reference_context.py"
T[B21]="tests/core/test_context_appearance.py"
T[B22]="tests/core/test_context.py::TestPropagate::test_associate_under_vmap_is_each_setting_alone tests/analysis/test_sweep.py"
T[B23]="tests/core/test_detector_bias.py"
T[B24]="tests/core/test_detector_bias.py::test_model_interface_blocks_equal_dense tests/test_reference_context.py::test_jax_context_with_detector_bias_model_and_regimes"
T[B25]="tests/io/test_programs.py"
T[B26]="tests/core/test_regimes.py::test_a_host_call_without_switching_computes_the_nominal_regime_alone"
T[B27]="tests/core/test_regimes.py::test_a_host_call_without_switching_computes_the_nominal_regime_alone"
T[B28]="tests/core/test_frame_buckets.py"
T[B29]="tests/core/test_frame_buckets.py"
T[B30]="tests/cli/test_compile_cache.py::test_a_second_run_compiles_nothing_and_writes_the_same_track"
T[B31]="tests/analysis/test_sweep.py::test_pad_frames_runs_the_bucket_with_the_same_metrics_and_shares_its_program"
T[B32]="tests/analysis/test_sweep.py::test_cli_pads_the_frames_and_reports_the_sequences_own"
T[B33]="tests/analysis/test_fit.py::test_pad_frames_gives_the_same_losses_and_nearby_shapes_share_the_objective"
T[B34]="tests/io/test_programs.py::test_a_stored_sweep_program_gives_the_same_metrics_and_a_new_store_loads_it tests/cli/test_compile_cache.py::test_a_second_sweep_of_a_nearby_length_traces_and_compiles_nothing"
T[B35]="tests/core/test_frame_buckets.py::test_smooth_is_the_unpadded_smoother_and_nearby_lengths_share_its_program"
T[B36]="tests/core/test_frame_buckets.py::test_smooth_is_the_unpadded_smoother_and_nearby_lengths_share_its_program"
for b in ${BUGS:-B01 B02 B03 B04 B05 B06 B07 B08 B09 B10 B11 B12 B13 B14 B15 B16 B17 B18 B19 B20 B21 B22 B23 B24 B25 B26 B27 B28 B29 B30 B31 B32 B33 B34 B35 B36}; do
  if ! patch -p1 -s --dry-run < benchmarks/suite_audit/$b.patch >/dev/null 2>&1; then echo "$b: patch does not apply"; continue; fi
  patch -p1 -s < benchmarks/suite_audit/$b.patch
  t0=$(date +%s)
  out=$(CI=true timeout 600 python -m pytest -q -p no:cacheprovider -x -n 2 ${T[$b]} 2>&1 | grep -E "^FAILED|^[0-9]+ (passed|failed)" | head -1 | cut -c1-160)
  echo "$b ($(( $(date +%s) - t0 )) s): $out"
  git checkout -q -- mhekf_jax; rm -f mhekf_jax/*/*.orig mhekf_jax/*.orig
done
git status --short
