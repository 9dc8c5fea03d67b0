// Helpers shared by the libFuzzer harnesses.
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <string>

namespace isocast::fuzz {

// A private scratch file for this process ("<stem>-<pid><extension>"), on
// /dev/shm when it exists (memory, not disk), else the temp folder.
std::filesystem::path scratch_file(const std::string& stem, const std::string& extension);

// Replaces the file's contents with the input bytes; aborts when it cannot
// (a harness that silently tests nothing is worse than one that stops).
void write_input(const std::filesystem::path& file, const std::uint8_t* data, std::size_t size);

}  // namespace isocast::fuzz
