#include "cvml/common/error.hpp"

namespace cvml {

namespace {
std::string joinMessage(std::string_view component, std::string_view message) {
  std::string out;
  out.reserve(component.size() + message.size() + 2);
  out.append(component).append(": ").append(message);
  // One line, always: a multi-line message from a library would break the tools' contract.
  for (char& c : out)
    if (c == '\n' || c == '\r') c = ' ';
  return out;
}
}  // namespace

Error::Error(std::string_view component, std::string_view message)
    : std::runtime_error(joinMessage(component, message)), component_(component), message_(message) {}

}  // namespace cvml
