#pragma once
// The project's one exception type.
//
// Every message starts with the component that raised it, then the subject, then the problem:
//   "stitch: tile tiles/a.png: no georeference"
// Tools catch cvml::Error in main, print what() as one line on stderr and exit 1.

#include <stdexcept>
#include <string>
#include <string_view>

namespace cvml {

class Error : public std::runtime_error {
 public:
  // component: a short lower-case name ("stitch", "geo", "npy"); message: the rest of the line.
  Error(std::string_view component, std::string_view message);

  const std::string& component() const noexcept { return component_; }
  // The message without the "component: " prefix.
  const std::string& message() const noexcept { return message_; }

 private:
  std::string component_;
  std::string message_;
};

// Throws cvml::Error(component, message) unless `condition` holds.
inline void require(bool condition, std::string_view component, std::string_view message) {
  if (!condition) throw Error(component, message);
}

}  // namespace cvml
