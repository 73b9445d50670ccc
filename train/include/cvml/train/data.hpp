#pragma once
// What a run's configuration means for its data and network: shared by cvml-train and cvml-eval so
// that evaluation sees exactly the inputs training saw (sizes, normalisation, target sigma).

#include <memory>
#include <string>

#include "cvml/loader/dataset.hpp"
#include "cvml/train/config.hpp"
#include "cvml/train/model.hpp"

namespace cvml::train {

struct DatasetRequest {
  std::string split;             // VIGOR: a split file; RobotCar: a split name (training, test1, ...)
  bool training = false;         // random offsets / semi-positives / orientation noise as configured
  bool all_pairs = false;        // VIGOR evaluation: positives and semi-positives, 4 samples per line
  bool orientations = false;     // the 16-orientation test (VIGOR: panorama shifts; RobotCar: patch rotations)
  double heading_noise_deg = 0;  // VIGOR evaluation: panorama shifted by U(-x, x) deg
  bool uint8 = false;            // raw RGB storage (for figures; the network input is normalised by the caller)
};

// The dataset's samples carry the heat-map target on the network's own map: k L x k L cells of
// 1 / k px for heatmapSubpixels(config) = k (loader target_subpixels).
std::shared_ptr<loader::Dataset> makeDataset(const TrainConfig& config, const DatasetRequest& request);
// The heat map's cells per satellite pixel and axis: model.output_subpixels, 1 for CVR (which
// regresses a point and ignores the option).
int heatmapSubpixels(const TrainConfig& config);
ModelOptions modelOptions(const TrainConfig& config);

}  // namespace cvml::train
