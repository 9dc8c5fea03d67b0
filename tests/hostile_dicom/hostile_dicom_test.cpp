// Hostile DICOM (issue 7): each case is made in a scratch folder from a
// valid file written by samples/dicom_writer.h (16 x 16, int16), then
// patched byte by byte or re-encoded with DCMTK. load_dicom must throw an
// IoError naming the file and the problem, describe_dicom must list it
// (where the header shows it), and neither may allocate for the hostile
// sizes: the C++ heap's peak and largest request stay under kHeapBound
// (alloc_meter.h), far below what honouring any of these headers needs
// (65535 x 65535 x 2 bytes = 8 GiB; 2^31 - 1 frames of FrameInfo > 400 GiB).
#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcpixel.h>
#include <dcmtk/dcmdata/dcpixseq.h>
#include <dcmtk/dcmdata/dcpxitem.h>
#include <dcmtk/dcmdata/dcrleerg.h>
#include <dcmtk/dcmdata/dctk.h>
#include <dcmtk/dcmjpeg/djencode.h>
#include <dcmtk/dcmjpeg/djrplol.h>
#include <gtest/gtest.h>

#include <cstring>
#include <fstream>
#include <numeric>
#include <random>

#include "io/dicom.h"
#include "io/dicom_file.h"
#include "io/error.h"
#include "samples/dicom_writer.h"
#include "tests/common/testing.h"
#include "tests/hostile_dicom/alloc_meter.h"

namespace isocast {
namespace {

namespace fs = std::filesystem;
using Bytes = std::vector<std::uint8_t>;

constexpr std::size_t kHeapBound = 32u << 20;  // 32 MiB; every input here is < 1 MiB

Bytes read_bytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return Bytes(std::istreambuf_iterator<char>(in), {});
}
void write_bytes(const fs::path& p, const Bytes& b) {
  std::ofstream(p, std::ios::binary).write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

void put_u16(Bytes& b, std::uint16_t v) {
  b.push_back(static_cast<std::uint8_t>(v));
  b.push_back(static_cast<std::uint8_t>(v >> 8));
}
void put_u32(Bytes& b, std::uint32_t v) {
  for (int s = 0; s < 32; s += 8) b.push_back(static_cast<std::uint8_t>(v >> s));
}
void set_u32(Bytes& b, std::size_t at, std::uint32_t v) {
  for (int s = 0; s < 4; ++s) b[at + s] = static_cast<std::uint8_t>(v >> (8 * s));
}
void set_u16(Bytes& b, std::size_t at, std::uint16_t v) {
  b[at] = static_cast<std::uint8_t>(v);
  b[at + 1] = static_cast<std::uint8_t>(v >> 8);
}
void put_tag(Bytes& b, std::uint16_t g, std::uint16_t e) {
  put_u16(b, g);
  put_u16(b, e);
}

// Offset of element (g,e) of the explicit little endian dataset (its tag
// followed by an upper-case VR), searched after the 132-byte preamble.
std::size_t find_element(const Bytes& b, std::uint16_t g, std::uint16_t e) {
  const std::uint8_t want[4] = {std::uint8_t(g), std::uint8_t(g >> 8), std::uint8_t(e), std::uint8_t(e >> 8)};
  for (std::size_t i = 132; i + 6 <= b.size(); ++i)
    if (std::memcmp(&b[i], want, 4) == 0 && std::isupper(b[i + 4]) && std::isupper(b[i + 5])) return i;
  ADD_FAILURE() << "element not found";
  return 0;
}

// An explicit-VR sequence (0040,0275) nested `depth` deep, all lengths
// undefined, each level one item; `close` writes the delimiters.
Bytes nested_undefined(int depth, bool close, bool explicit_vr = true) {
  Bytes b;
  for (int d = 0; d < depth; ++d) {
    put_tag(b, 0x0040, 0x0275);
    if (explicit_vr) {
      b.push_back('S'), b.push_back('Q'), put_u16(b, 0);
    }
    put_u32(b, 0xFFFFFFFF);
    put_tag(b, 0xFFFE, 0xE000);
    put_u32(b, 0xFFFFFFFF);
  }
  for (int d = 0; close && d < depth; ++d) {
    put_tag(b, 0xFFFE, 0xE00D), put_u32(b, 0);
    put_tag(b, 0xFFFE, 0xE0DD), put_u32(b, 0);
  }
  return b;
}

// The same nesting with defined lengths (built from the inside out).
Bytes nested_defined(int depth) {
  Bytes inner;
  for (int d = 0; d < depth; ++d) {
    Bytes item;
    put_tag(item, 0xFFFE, 0xE000), put_u32(item, static_cast<std::uint32_t>(inner.size()));
    item.insert(item.end(), inner.begin(), inner.end());
    Bytes seq;
    put_tag(seq, 0x0040, 0x0275), seq.push_back('S'), seq.push_back('Q'), put_u16(seq, 0);
    put_u32(seq, static_cast<std::uint32_t>(item.size()));
    seq.insert(seq.end(), item.begin(), item.end());
    inner = std::move(seq);
  }
  return inner;
}

bool has(const std::string& text, const std::string& needle) { return text.find(needle) != std::string::npos; }

class HostileDicom : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = testing::scratch_dir(std::string("hostile_") + info->name());
    std::vector<std::int16_t> v(16 * 16 * 2);
    std::iota(v.begin(), v.end(), std::int16_t(-100));
    DicomWriteOptions o;
    o.file_prefix = "base";
    const auto files = write_dicom_series(Volume::from_int16({16, 16, 2}, v), dir_ / "base", o);
    base_ = files.at(0);
    file_ = dir_ / "hostile.dcm";
  }
  // Writes the case, loads it; returns the IoError's text (fails the test
  // when it loads) and checks the heap stayed bounded.
  std::string load_error(const Bytes& bytes) {
    write_bytes(file_, bytes);
    return load_error();
  }
  std::string load_error() {
    testing::alloc_meter::reset();
    std::string what;
    try {
      load_dicom(file_, {});
      ADD_FAILURE() << "loaded without error";
    } catch (const IoError& e) {
      what = e.what();
    }
    EXPECT_LT(testing::alloc_meter::peak_bytes(), kHeapBound);
    EXPECT_LT(testing::alloc_meter::largest_request(), kHeapBound);
    EXPECT_TRUE(has(what, file_.string())) << what;
    return what;
  }
  // The first problem describe_dicom lists for the file (which names it):
  // of its series, or, when it cannot tell its series, as an unreadable file.
  std::string described_problem() {
    testing::alloc_meter::reset();
    std::vector<std::string> unreadable;
    const auto listed = describe_dicom(file_, {}, &unreadable);
    EXPECT_LT(testing::alloc_meter::peak_bytes(), kHeapBound);
    std::string problem;
    if (listed.size() == 1 && !listed[0].problems.empty() && unreadable.empty()) problem = listed[0].problems[0];
    else if (listed.empty() && unreadable.size() == 1) problem = unreadable[0];
    else ADD_FAILURE() << "no problem listed";
    EXPECT_TRUE(has(problem, file_.filename().string())) << problem;
    return problem;
  }
  // Re-encodes the base file in `xfer` with DCMTK's encoders.
  void encode_base(E_TransferSyntax xfer, const DcmRepresentationParameter* param = nullptr) {
    DcmRLEEncoderRegistration::registerCodecs();
    DJEncoderRegistration::registerCodecs();
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(base_.c_str()).good());
    ASSERT_TRUE(ff.getDataset()->chooseRepresentation(xfer, param).good());
    ASSERT_TRUE(ff.saveFile(file_.c_str(), xfer).good());
  }
  // The fragments of the encapsulated file_ (item 0 is the offset table).
  template <class Edit>
  void edit_fragment(unsigned long index, Edit edit) {
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(file_.c_str()).good());
    DcmDataset* ds = ff.getDataset();
    DcmElement* el = nullptr;
    ASSERT_TRUE(ds->findAndGetElement(DCM_PixelData, el).good());
    DcmPixelSequence* seq = nullptr;
    ASSERT_TRUE(static_cast<DcmPixelData*>(el)->getEncapsulatedRepresentation(ds->getOriginalXfer(), nullptr, seq).good());
    DcmPixelItem* item = nullptr;
    ASSERT_TRUE(seq->getItem(item, index).good());
    Uint8* data = nullptr;
    ASSERT_TRUE(item->getUint8Array(data).good());
    Bytes frag(data, data + item->getLength());
    edit(frag);
    ASSERT_TRUE(item->putUint8Array(frag.data(), static_cast<Uint32>(frag.size())).good());
    ASSERT_TRUE(ff.saveFile(file_.c_str(), ds->getOriginalXfer()).good());
  }
  void edit_file(const std::function<void(DcmDataset&)>& change) {
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(file_.c_str()).good());
    ff.getDataset()->loadAllDataIntoMemory();
    change(*ff.getDataset());
    ASSERT_TRUE(ff.saveFile(file_.c_str(), EXS_Unknown).good());
  }
  fs::path dir_, base_, file_;
};

TEST_F(HostileDicom, BaseFileLoads) {
  fs::copy_file(base_, file_);
  const Volume v = load_dicom(file_, {});
  EXPECT_EQ(v.dims, (std::array<std::int64_t, 3>{16, 16, 1}));
  EXPECT_EQ(v.value(0, 0, 0), -100.0f);
  EXPECT_EQ(v.value(15, 15, 0), 155.0f);
  EXPECT_EQ(dicom::check_structure(file_), "");
}

TEST_F(HostileDicom, PixelDataValueLengthLargerThanTheFile) {
  Bytes b = read_bytes(base_);
  const std::size_t at = find_element(b, 0x7FE0, 0x0010);
  set_u32(b, at + 8, 0x7FFFFFFE);
  const std::string e = load_error(b);
  EXPECT_TRUE(has(e, "Value Length 2147483646 of PixelData (7FE0,0010) exceeds the 512 bytes left in the file")) << e;
  EXPECT_TRUE(has(described_problem(), "Value Length 2147483646 of PixelData (7FE0,0010)"));
}

TEST_F(HostileDicom, ShortValueLengthLargerThanTheFile) {
  Bytes b = read_bytes(base_);
  const std::size_t at = find_element(b, 0x0008, 0x103E);  // SeriesDescription, LO: a 2-byte length
  set_u16(b, at + 6, 0xFFF0);
  const std::string e = load_error(b);
  EXPECT_TRUE(has(e, "Value Length 65520 of SeriesDescription (0008,103E) exceeds the")) << e;
}

TEST_F(HostileDicom, PixelDataShorterThanRowsColumnsFrames) {
  fs::copy_file(base_, file_);
  edit_file([](DcmDataset& d) { d.putAndInsertString(DCM_NumberOfFrames, "3"); });
  std::string e = load_error();
  EXPECT_TRUE(has(e, "PixelData (7FE0,0010) holds 512 bytes, but Rows x Columns x NumberOfFrames x BitsAllocated/8 needs 1536")) << e;
  EXPECT_TRUE(has(described_problem(), "holds 512 bytes"));
  edit_file([](DcmDataset& d) {
    d.putAndInsertString(DCM_NumberOfFrames, "1");
    d.putAndInsertUint16(DCM_Rows, 17);
  });
  e = load_error();
  EXPECT_TRUE(has(e, "holds 512 bytes, but Rows x Columns x NumberOfFrames x BitsAllocated/8 needs 544")) << e;
}

TEST_F(HostileDicom, Rows65535Columns65535) {
  fs::copy_file(base_, file_);
  edit_file([](DcmDataset& d) {
    d.putAndInsertUint16(DCM_Rows, 65535);
    d.putAndInsertUint16(DCM_Columns, 65535);
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "needs 8589672450")) << e;  // 65535^2 x 2
  EXPECT_TRUE(has(described_problem(), "needs 8589672450"));
}

TEST_F(HostileDicom, Rows65535Columns65535Compressed) {
  encode_base(EXS_RLELossless);
  edit_file([](DcmDataset& d) {
    d.putAndInsertUint16(DCM_Rows, 65535);
    d.putAndInsertUint16(DCM_Columns, 65535);
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "(65535 x 65535 x 1) would decode to 8589672450 bytes")) << e;
  EXPECT_TRUE(has(e, "refused as implausible")) << e;
}

// RLE is PackBits: a segment's bytes expand at most 64 times, so an RLE
// file decodes to at most 64 times its size (the general bound for codecs
// without one is 4096:1). A 17 kB RLE file claiming 4096 x 4096 16-bit
// samples (32 MiB) is refused before DCMTK's decoder allocates them.
TEST_F(HostileDicom, RleDecodesToAtMost64TimesTheFile) {
  encode_base(EXS_RLELossless);
  edit_file([](DcmDataset& d) {
    std::vector<Uint8> noise(16384);
    std::mt19937 rng(3);
    for (auto& b : noise) b = static_cast<Uint8>(rng());
    ASSERT_TRUE(d.putAndInsertUint8Array(DcmTag(0x0009, 0x1010, EVR_OB), noise.data(), 16384).good());
  });
  ASSERT_EQ(load_dicom(file_, {}).value(15, 15, 0), 155.0f);  // sound with its own Rows and Columns
  edit_file([](DcmDataset& d) {
    d.putAndInsertUint16(DCM_Rows, 4096);
    d.putAndInsertUint16(DCM_Columns, 4096);
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "(4096 x 4096 x 1) would decode to 33554432 bytes")) << e;
  EXPECT_TRUE(has(e, "(more than 64:1, RLE Lossless): refused as implausible")) << e;
}

TEST_F(HostileDicom, NumberOfFrames2To31Minus1) {
  fs::copy_file(base_, file_);
  edit_file([](DcmDataset& d) { d.putAndInsertString(DCM_NumberOfFrames, "2147483647"); });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "NumberOfFrames (0028,0008) is 2147483647")) << e;
  EXPECT_TRUE(has(described_problem(), "NumberOfFrames (0028,0008) is 2147483647"));
}

TEST_F(HostileDicom, NumberOfFrames2To31Minus1Compressed) {
  encode_base(EXS_RLELossless);
  edit_file([](DcmDataset& d) { d.putAndInsertString(DCM_NumberOfFrames, "2147483647"); });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "NumberOfFrames (0028,0008) is 2147483647")) << e;
}

// Inserts `what` in front of PixelData.
Bytes insert_before_pixels(const Bytes& base, const Bytes& what) {
  Bytes b = base;
  const std::size_t at = find_element(b, 0x7FE0, 0x0010);
  b.insert(b.begin() + static_cast<std::ptrdiff_t>(at), what.begin(), what.end());
  return b;
}

TEST_F(HostileDicom, SequenceNested20000DeepUndefinedLengths) {
  const std::string e = load_error(insert_before_pixels(read_bytes(base_), nested_undefined(20000, true)));
  EXPECT_TRUE(has(e, "sequences nested more than 64 deep (at RequestAttributesSequence (0040,0275))")) << e;
  EXPECT_TRUE(has(described_problem(), "nested more than 64 deep"));
}

TEST_F(HostileDicom, SequenceNested20000DeepImplicitVR) {
  DcmFileFormat ff;
  ASSERT_TRUE(ff.loadFile(base_.c_str()).good());
  ASSERT_TRUE(ff.saveFile(file_.c_str(), EXS_LittleEndianImplicit).good());
  Bytes b = read_bytes(file_);
  // Implicit VR: PixelData is the tag followed by a 4-byte length.
  const std::uint8_t tag[4] = {0xE0, 0x7F, 0x10, 0x00};
  std::size_t at = 0;
  for (std::size_t i = 132; i + 4 <= b.size(); ++i)
    if (std::memcmp(&b[i], tag, 4) == 0) at = i;
  ASSERT_GT(at, 0u);
  const Bytes nest = nested_undefined(20000, true, false);
  b.insert(b.begin() + static_cast<std::ptrdiff_t>(at), nest.begin(), nest.end());
  const std::string e = load_error(b);
  EXPECT_TRUE(has(e, "nested more than 64 deep")) << e;
}

TEST_F(HostileDicom, SequenceNestingAtTheCapLoadsOneDeeperIsRefused) {
  write_bytes(file_, insert_before_pixels(read_bytes(base_), nested_undefined(64, true)));
  EXPECT_EQ(load_dicom(file_, {}).value(15, 15, 0), 155.0f);
  write_bytes(file_, insert_before_pixels(read_bytes(base_), nested_defined(64)));
  EXPECT_EQ(load_dicom(file_, {}).value(15, 15, 0), 155.0f);
  EXPECT_TRUE(has(load_error(insert_before_pixels(read_bytes(base_), nested_undefined(65, true))), "nested more than 64"));
  EXPECT_TRUE(has(load_error(insert_before_pixels(read_bytes(base_), nested_defined(65))), "nested more than 64"));
}

TEST_F(HostileDicom, EndlessSequenceWithoutDelimiters) {
  // Undefined-length sequences and items, opened and never closed, to the
  // end of the file (no PixelData follows).
  Bytes b = read_bytes(base_);
  b.resize(find_element(b, 0x7FE0, 0x0010));
  const Bytes open = nested_undefined(3, false);
  b.insert(b.end(), open.begin(), open.end());
  std::string e = load_error(b);
  EXPECT_TRUE(has(e, "the file ends inside an item with undefined length (no item delimiter)")) << e;
  // Items closed but the sequence never: 10,000 empty items then the end.
  b.resize(b.size() - open.size());
  put_tag(b, 0x0040, 0x0275), b.push_back('S'), b.push_back('Q'), put_u16(b, 0), put_u32(b, 0xFFFFFFFF);
  for (int i = 0; i < 10000; ++i) put_tag(b, 0xFFFE, 0xE000), put_u32(b, 0);
  e = load_error(b);
  EXPECT_TRUE(has(e, "the file ends inside sequence RequestAttributesSequence (0040,0275) with undefined length (no sequence delimiter)")) << e;
  EXPECT_TRUE(has(described_problem(), "no sequence delimiter"));
}

TEST_F(HostileDicom, RleSegmentOffsetsPastTheFragment) {
  encode_base(EXS_RLELossless);
  ASSERT_EQ(load_dicom(file_, {}).value(15, 15, 0), 155.0f);  // the RLE file itself is sound
  // RLE header (PS3.5 G.5): segment count, then 15 offsets; 16-bit: 2 segments.
  edit_fragment(1, [](Bytes& frag) { set_u32(frag, 8, static_cast<std::uint32_t>(frag.size()) + 1000); });
  std::string e = load_error();
  EXPECT_TRUE(has(e, "RLE segment 2 starts at byte")) << e;
  EXPECT_TRUE(has(e, "past the end of its")) << e;
  encode_base(EXS_RLELossless);
  edit_fragment(1, [](Bytes& frag) { set_u32(frag, 0, 9); });  // 9 segments for 1 sample of 16 bits
  e = load_error();
  EXPECT_TRUE(has(e, "RLE header has 9 segments, expected 2")) << e;
}

TEST_F(HostileDicom, JpegFragmentTruncated) {
  const DJ_RPLossless lossless(1, 0);
  encode_base(EXS_JPEGProcess14SV1, &lossless);
  ASSERT_EQ(load_dicom(file_, {}).value(15, 15, 0), 155.0f);  // lossless: exact
  edit_fragment(1, [](Bytes& frag) { frag.resize(frag.size() / 2 & ~std::size_t(1)); });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "JPEG")) << e;
  EXPECT_TRUE(has(e, "truncated")) << e;
}

// DCMTK 3.6.7's JPEG decoder never moves past a TEM marker (FF 01) while it
// looks for the frame header's precision: a fragment with one after SOI
// hung the load (fuzz_dicom). Refused before DCMTK decodes.
TEST_F(HostileDicom, JpegTemMarkerBeforeTheFrameHeaderIsRefused) {
  const DJ_RPLossless lossless(1, 0);
  encode_base(EXS_JPEGProcess14SV1, &lossless);
  edit_fragment(1, [](Bytes& frag) {
    ASSERT_EQ(frag[0], 0xFF);
    ASSERT_EQ(frag[1], 0xD8);  // SOI
    const std::uint8_t tem[2] = {0xFF, 0x01};
    frag.insert(frag.begin() + 2, tem, tem + 2);
  });
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "JPEG fragment 0 has a TEM marker (FF 01) at byte 2 before its frame header")) << e;
  const fs::path input = fs::path(ISOCAST_SOURCE_DIR) / "tests" / "fuzz_regressions" / "inputs" /
                         "dicom_timeout_jpeg_tem_70e721a4.dcm";
  EXPECT_TRUE(has(load_error(read_bytes(input)), "has a TEM marker (FF 01)"));
}

// fuzz_dicom (CI, stop 22): a deflated file whose (0002,0000) group length
// also covers an element of group 0013. DCMTK read that element as meta
// information, the pre-scan as the first dataset element, so the two began
// inflating at different bytes and DCMTK allocated a Value Length of 1.2 GB
// the pre-scan never saw. Both now end the meta group at its last (0002,xxxx)
// element; the input is refused without a large allocation.
TEST_F(HostileDicom, MetaGroupLengthOverAnotherGroupsElement) {
  const fs::path input = fs::path(ISOCAST_SOURCE_DIR) / "tests" / "fuzz_regressions" / "inputs" /
                         "dicom_oom_meta_group_length_4e3609fe.dcm";
  const std::string e = load_error(read_bytes(input));
  EXPECT_TRUE(has(e, "cannot be read as DICOM")) << e;
  // A sound deflated file whose meta group is followed by a group-0013
  // element that its group length covers: the pre-scan refuses it, and
  // DCMTK no longer reads that element as meta information.
  encode_base(EXS_DeflatedLittleEndianExplicit);
  ASSERT_EQ(load_dicom(file_, {}).value(15, 15, 0), 155.0f);  // the deflated file itself is sound
  Bytes b = read_bytes(file_);
  const std::size_t end_of_meta = 132 + 12 + (b[140] | b[141] << 8 | b[142] << 16 | std::size_t(b[143]) << 24);
  Bytes extra;
  put_tag(extra, 0x0013, 0x0000), extra.push_back('U'), extra.push_back('L'), put_u16(extra, 4), put_u32(extra, 0);
  b.insert(b.begin() + static_cast<std::ptrdiff_t>(end_of_meta), extra.begin(), extra.end());
  set_u32(b, 140, static_cast<std::uint32_t>(end_of_meta + extra.size() - 144));
  EXPECT_TRUE(has(load_error(b), "cannot be read as DICOM"));
  dicom::initialise_dcmtk();
  DcmFileFormat ff;
  if (ff.loadFile(file_.c_str()).good()) {
    EXPECT_FALSE(ff.getMetaInfo()->tagExists(DcmTagKey(0x0013, 0x0000)));
  }
}

// A deflated dataset is inflated by DCMTK into memory element by element; a
// 40 MB value of zeros deflates to about 40 kB. Refused before DCMTK reads
// it (more than 128:1, io/dicom_structure.cpp kMaxInflateRatio).
TEST_F(HostileDicom, DeflateBombIsRefusedBeforeInflating) {
  encode_base(EXS_DeflatedLittleEndianExplicit);
  edit_file([](DcmDataset& d) {
    std::vector<Uint8> zeros(40u << 20, 0);
    ASSERT_TRUE(d.putAndInsertUint8Array(DcmTag(0x0009, 0x1010, EVR_OB), zeros.data(),
                                         static_cast<unsigned long>(zeros.size())).good());
  });
  ASSERT_LT(fs::file_size(file_), 1u << 20);
  const std::string e = load_error();
  EXPECT_TRUE(has(e, "the deflated dataset inflates to more than")) << e;
  EXPECT_TRUE(has(e, ":1): refused as implausible")) << e;
}

// The pre-scan refuses nothing DCMTK reads: every real DICOM file that
// DCMTK loads passes check_structure.
TEST(HostileDicomRealData, EveryReadableRealFilePassesTheStructureCheck) {
  ISOCAST_REQUIRE_REAL("");
  dicom::initialise_dcmtk();
  int checked = 0;
  for (const auto& entry : fs::recursive_directory_iterator(testing::real_data())) {
    if (!entry.is_regular_file()) continue;
    const auto ext = entry.path().extension().string();
    if (ext == ".md" || ext == ".json" || ext == ".nii" || ext == ".gz" || ext == ".txt") continue;
    DcmFileFormat ff;
    if (!ff.loadFile(entry.path().c_str(), EXS_Unknown, EGL_noChange, 4096).good()) continue;
    if (ff.getDataset()->card() == 0) continue;
    EXPECT_EQ(dicom::check_structure(entry.path()), "") << entry.path();
    ++checked;
  }
  EXPECT_GT(checked, 500);
}

}  // namespace
}  // namespace isocast
