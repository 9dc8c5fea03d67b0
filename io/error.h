// Typed errors for loading and writing: each names the file and what is wrong.
#pragma once

#include <stdexcept>
#include <string>

namespace isocast {

class IoError : public std::runtime_error {
 public:
  IoError(std::string file, const std::string& what)
      : std::runtime_error(file.empty() ? what : file + ": " + what), file_(std::move(file)) {}
  const std::string& file() const { return file_; }

 private:
  std::string file_;
};

}  // namespace isocast
