#include "cvml/train/data.hpp"

#include "cvml/common/error.hpp"
#include "cvml/loader/datasets.hpp"

namespace cvml::train {

ModelOptions modelOptions(const TrainConfig& c) {
  ModelOptions m;
  m.satellite_size = c.model.satellite_size;
  m.cells = c.model.cells;
  m.satellite_stride = c.model.satellite_stride;
  m.ground_height = c.data.ground_height;
  m.ground_width = c.data.ground_width;
  m.fusion = parseFusion(c.model.fusion);
  m.width = c.model.width;
  m.decoder_floor = c.model.decoder_floor;
  m.heads = c.model.heads;
  m.ground_pool = c.model.ground_pool;
  m.ground_every_stage = c.model.ground_every_stage;
  m.matching_every_stage = c.model.matching_every_stage;
  m.decoder_norm = parseNorm(c.model.decoder_norm);
  m.matching_gain = c.model.matching_gain;
  m.output_subpixels = c.model.output_subpixels;
  m.encoder_norm = parseNorm(c.model.encoder_norm);
  m.keep_prob = c.model.keep_prob;
  m.check();
  return m;
}

int heatmapSubpixels(const TrainConfig& c) {
  return c.model.arch == "cvr" ? 1 : c.model.output_subpixels;
}

std::shared_ptr<loader::Dataset> makeDataset(const TrainConfig& c, const DatasetRequest& r) {
  loader::ImageFormat fmt{r.uint8 ? loader::Storage::kUInt8 : loader::parseStorage(c.data.storage),
                          loader::parseNormalization(c.data.normalization)};
  if (c.data.dataset == "vigor") {
    loader::VigorDatasetOptions o;
    o.root = c.data.root;
    o.split = r.split;
    o.city = c.data.city;
    o.labels = parseEnum(data::kVigorLabelsNames, c.data.labels, "train", "data.labels");
    o.semi_positives = r.training && c.data.semi_positives;
    o.all_pairs = !r.training && r.all_pairs;
    o.orientations = r.orientations;
    o.orientation_noise_deg = r.training ? c.data.orientation_noise_deg : r.heading_noise_deg;
    o.augment = r.training ? parseEnum(loader::kVigorAugmentNames, c.data.augment, "train", "data.augment")
                           : loader::VigorAugment::kNone;
    o.pano_width = c.data.ground_width;
    o.pano_height = c.data.ground_height;
    o.satellite_size = c.model.satellite_size;
    o.satellite_cache_mb = c.data.satellite_cache_mb;
    o.target_sigma_px = c.train.target_sigma_px;  // 0 = the paper's, scaled to L (the loader's default)
    o.target_subpixels = heatmapSubpixels(c);
    o.format = fmt;
    return std::make_shared<loader::VigorDataset>(o);
  }
  if (r.all_pairs) throw Error("eval", "positives + semi-positives exist for VIGOR only (this run is RobotCar)");
  if (r.heading_noise_deg > 0) throw Error("eval", "heading noise is a VIGOR test (this run is RobotCar)");
  loader::RobotCarDatasetOptions o;
  o.root = c.data.root;
  o.split = r.split;
  o.map = c.data.map;
  o.sampler.mode = r.orientations ? data::SampleMode::kOrientations
                   : r.training   ? data::SampleMode::kTrain
                                  : data::SampleMode::kTest;
  o.sampler.patch_size = c.model.satellite_size;
  o.sampler.seed = c.train.seed;
  o.sampler.edge = parseEnum(data::kEdgePolicyNames, c.data.edge, "train", "data.edge");  // error | pad (check())
  o.ground_width = c.data.ground_width;
  o.ground_height = c.data.ground_height;
  o.target_sigma_px = c.train.target_sigma_px;
  o.target_subpixels = heatmapSubpixels(c);
  o.format = fmt;
  return std::make_shared<loader::RobotCarDataset>(o);
}

}  // namespace cvml::train
