#pragma once
// LibTorch pulls in glog, whose CHECK macro would replace Catch's: include LibTorch first, drop
// glog's CHECK, then Catch. Every torch test includes this instead of catch.hpp directly.
#include <torch/torch.h>
#undef CHECK
#include <catch2/catch.hpp>
