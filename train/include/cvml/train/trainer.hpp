#pragma once
// The training loop behind cvml-train: shared-memory loaders -> the paper's network (or CVR) ->
// Adam, validation every epoch, the best epoch kept, checkpoints that resume bit-identically on CPU.
//
// Run folder (made at the start; refused if it exists without overwrite/resume):
//   config.toml          the resolved configuration (TrainConfig::toToml)
//   log.txt              what was printed
//   metrics_steps.csv    epoch,step,batch,loss,loss_out,loss_sim,samples_per_s,stall,lr (the step's rate)
//   metrics_epochs.csv   epoch,steps,train_loss,val_mean_m,val_median_m,val_mean_prob_gt,cvr_sigma_px,
//                        val_temperature,seconds
//   checkpoint.pt        model, Adam state, torch's CPU generator, loader position, epoch/step,
//                        best-so-far, the weight average if any (a LibTorch archive; written
//                        atomically at every epoch end and every train.checkpoint_every steps)
//   best_weights.pt      the state dict of the epoch with the lowest validation mean error
//   last_weights.pt      the state dict after the last epoch   (both readable by Python's torch.load)
// With train.ema_decay (weight_average.hpp) validation sees, and both weights files hold, the
// exponential moving average of the weights; Adam steps the raw ones (checkpoint.pt's model).
// Units: errors in metres (the argmax cell's centre vs the camera pixel, times the sample's m/px);
// prob_gt = the raw heat map's (softmax(logits)) value in the camera's cell (1 / k px wide at
// model.output_subpixels k, so comparable only between runs of the same k). CVR: its offset
// prediction's error, and cvr_sigma_px = the RMS of its validation errors in pixels (its
// Gaussian's sigma, paper Sec. 4.2).
// The network: val_temperature = the maximum-likelihood temperature of its heat maps on that
// validation (metrics.hpp, TemperatureFit; cvml-eval applies the one of the weights it evaluates).
//
// Resume: the loader restarts at the saved (epoch, batch), the generator and Adam state are
// restored, and metrics_steps.csv is cut back to the checkpoint's step, so a killed and resumed run
// ends with the same weights, bit for bit, as an uninterrupted one (CPU, same thread count).

#include <cstdint>
#include <filesystem>
#include <string>
#include <vector>

#include "cvml/train/config.hpp"

namespace cvml::train {

struct TrainOptions {
  TrainConfig config;
  std::filesystem::path run_dir;
  bool overwrite = false;  // replace an existing run folder (one with a config.toml only)
  bool resume = false;     // continue from run_dir/checkpoint.pt
};

struct TrainResult {
  int epochs = 0;          // epochs completed (in all sessions)
  std::int64_t steps = 0;  // optimiser steps (in all sessions)
  int best_epoch = -1;
  double best_val_mean_m = 0;  // (NaN without validation)
  double last_train_loss = 0;
  double stall_fraction = 0;  // time waiting for the loader / training time, this session
};

TrainResult runTraining(const TrainOptions& options);

}  // namespace cvml::train
