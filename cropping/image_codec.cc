#include "cropping/image_codec.h"

#include <png.h>

#include <csetjmp>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <stdexcept>
#include <vector>

// jpeglib.h needs <cstdio> before it.
#include <jerror.h>
#include <jpeglib.h>

#include "geometry/error.h"

namespace xvc {
namespace {

// ---- JPEG ----------------------------------------------------------------------------------

struct JpegErrorManager {
  jpeg_error_mgr base;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX] = {0};
  char warning[JMSG_LENGTH_MAX] = {0};
  bool data_ended_early = false;
};

// libjpeg's progress hook, used to stop a decode with too many scans as soon as it reaches them.
struct JpegScanLimit {
  jpeg_progress_mgr base;
  JpegErrorManager* manager = nullptr;
  int max_scans = 0;
};

void JpegProgress(j_common_ptr info) {
  auto* limit = reinterpret_cast<JpegScanLimit*>(info->progress);
  if (!info->is_decompressor) return;
  const int scans = reinterpret_cast<j_decompress_ptr>(info)->input_scan_number;
  if (scans > limit->max_scans) {
    std::snprintf(limit->manager->message, sizeof(limit->manager->message),
                  "more than %d scans (a crafted file: each scan is decoded in full)",
                  limit->max_scans);
    std::longjmp(limit->manager->jump, 1);
  }
}

void JpegErrorExit(j_common_ptr info) {
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  (*info->err->format_message)(info, manager->message);
  std::longjmp(manager->jump, 1);
}

// Keeps the first warning instead of printing it; notes when the data ended before the image did
// (libjpeg then fills the rest with grey).
void JpegEmitMessage(j_common_ptr info, int level) {
  if (level >= 0) return;  // trace output
  auto* manager = reinterpret_cast<JpegErrorManager*>(info->err);
  ++info->err->num_warnings;
  if (info->err->msg_code == JWRN_JPEG_EOF || info->err->msg_code == JWRN_HIT_MARKER) {
    if (!manager->data_ended_early) (*info->err->format_message)(info, manager->message);
    manager->data_ended_early = true;
  }
  if (manager->warning[0] == 0) (*info->err->format_message)(info, manager->warning);
}

// Everything the decoder writes lives here, outside the function that calls setjmp.
struct JpegDecode {
  JpegErrorManager manager;
  JpegScanLimit scan_limit;
  cv::Mat pixels;           // BGR, or grey
  std::vector<uchar> cmyk;  // one row, for CMYK/YCCK files
  int full_width = 0, full_height = 0;
};

// Adobe's inverted CMYK (what Photoshop writes, and what cv::imdecode assumes) to BGR, one row.
void CmykRowToBgr(const uchar* in, int width, uchar* out) {
  for (int x = 0; x < width; ++x, in += 4, out += 3) {
    const int k = in[3];
    out[2] = static_cast<uchar>(k - (((255 - in[0]) * k) >> 8));
    out[1] = static_cast<uchar>(k - (((255 - in[1]) * k) >> 8));
    out[0] = static_cast<uchar>(k - (((255 - in[2]) * k) >> 8));
  }
}

// One CMYK row to grey: BGR as above, then ITU-R 601 luma as cv::cvtColor rounds it.
void CmykRowToGrey(const uchar* in, int width, uchar* out) {
  for (int x = 0; x < width; ++x, in += 4) {
    uchar bgr[3];
    CmykRowToBgr(in, 1, bgr);
    out[x] = static_cast<uchar>((bgr[0] * 1868 + bgr[1] * 9617 + bgr[2] * 4899 + 8192) >> 14);
  }
}

bool DecodeJpeg(const std::string& data, int scale, bool grey, const DecodeLimits& limits,
                JpegDecode* state) {
  jpeg_decompress_struct info;
  info.err = jpeg_std_error(&state->manager.base);
  state->manager.base.error_exit = JpegErrorExit;
  state->manager.base.emit_message = JpegEmitMessage;
  if (setjmp(state->manager.jump)) {
    jpeg_destroy_decompress(&info);
    return false;
  }
  jpeg_create_decompress(&info);
  // libjpeg's memory manager refuses to allocate beyond this (its whole-image buffers included:
  // without a backing store a request past it is an error, not an allocation).
  info.mem->max_memory_to_use = static_cast<long>(limits.max_decoder_bytes);
  state->scan_limit.base.progress_monitor = JpegProgress;
  state->scan_limit.manager = &state->manager;
  state->scan_limit.max_scans = limits.max_jpeg_scans;
  info.progress = &state->scan_limit.base;
  jpeg_mem_src(&info, reinterpret_cast<const unsigned char*>(data.data()),
               static_cast<unsigned long>(data.size()));
  jpeg_read_header(&info, TRUE);
  state->full_width = static_cast<int>(info.image_width);
  state->full_height = static_cast<int>(info.image_height);
  const int64_t pixels = int64_t{info.image_width} * info.image_height;
  if (pixels > limits.max_pixels) {
    std::snprintf(state->manager.message, sizeof(state->manager.message),
                  "%ux%u pixels, more than %lld (the decompression-bomb limit)", info.image_width,
                  info.image_height, static_cast<long long>(limits.max_pixels));
    jpeg_destroy_decompress(&info);
    return false;
  }
  // Huffman-coded DCT data take at least one bit per block of the first component (its DC codes):
  // a file declaring more blocks is truncated or crafted (the whole-image buffers of a progressive
  // JPEG would be allocated before any of it is read).
  if (!info.arith_code && info.num_components > 0 &&
      int64_t(data.size()) * 8 <
          int64_t{info.comp_info[0].width_in_blocks} * info.comp_info[0].height_in_blocks) {
    std::snprintf(state->manager.message, sizeof(state->manager.message),
                  "%ux%u pixels declared in only %zu bytes (truncated or crafted)",
                  info.image_width, info.image_height, data.size());
    jpeg_destroy_decompress(&info);
    return false;
  }
  info.scale_num = 1;
  info.scale_denom = static_cast<unsigned int>(scale);
  const bool cmyk = info.jpeg_color_space == JCS_CMYK || info.jpeg_color_space == JCS_YCCK;
  // Greyscale files are replicated by libjpeg for BGR; colour files give their luminance for grey.
  info.out_color_space = cmyk ? JCS_CMYK : grey ? JCS_GRAYSCALE : JCS_EXT_BGR;
  jpeg_start_decompress(&info);
  const int width = static_cast<int>(info.output_width);
  try {
    state->pixels.create(static_cast<int>(info.output_height), width, grey ? CV_8UC1 : CV_8UC3);
    if (cmyk) state->cmyk.resize(size_t(width) * 4);
  } catch (...) {  // out of memory: libjpeg's own memory goes first
    jpeg_destroy_decompress(&info);
    throw;
  }
  while (info.output_scanline < info.output_height) {
    const int y = static_cast<int>(info.output_scanline);
    JSAMPROW row = cmyk ? state->cmyk.data() : state->pixels.ptr<uchar>(y);
    jpeg_read_scanlines(&info, &row, 1);
    if (cmyk) {
      if (grey)
        CmykRowToGrey(state->cmyk.data(), width, state->pixels.ptr<uchar>(y));
      else
        CmykRowToBgr(state->cmyk.data(), width, state->pixels.ptr<uchar>(y));
    }
  }
  jpeg_finish_decompress(&info);
  jpeg_destroy_decompress(&info);
  return !state->manager.data_ended_early;
}

// ---- PNG -----------------------------------------------------------------------------------

struct PngDecode {
  const std::string* data = nullptr;
  size_t at = 0;
  bool grey = false;
  int64_t max_pixels = 0;
  char message[256] = {0};
  char warning[256] = {0};
  cv::Mat pixels;  // BGR, or grey
  std::vector<png_bytep> rows;
  int width = 0, height = 0;
};

void PngError(png_structp png, png_const_charp message) {
  auto* state = static_cast<PngDecode*>(png_get_error_ptr(png));
  std::snprintf(state->message, sizeof(state->message), "%s", message);
  png_longjmp(png, 1);
}

void PngWarning(png_structp png, png_const_charp message) {
  auto* state = static_cast<PngDecode*>(png_get_error_ptr(png));
  if (state->warning[0] == 0) std::snprintf(state->warning, sizeof(state->warning), "%s", message);
}

void PngRead(png_structp png, png_bytep out, png_size_t count) {
  auto* state = static_cast<PngDecode*>(png_get_io_ptr(png));
  if (count > state->data->size() - state->at) png_error(png, "the file ends early (truncated)");
  std::memcpy(out, state->data->data() + state->at, count);
  state->at += count;
}

bool DecodePng(PngDecode* state) {
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, state, PngError, PngWarning);
  if (png == nullptr) {
    std::snprintf(state->message, sizeof(state->message), "libpng could not start");
    return false;
  }
  png_infop info = png_create_info_struct(png);
  if (info == nullptr) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    std::snprintf(state->message, sizeof(state->message), "libpng could not start");
    return false;
  }
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    return false;
  }
  png_set_read_fn(png, state, PngRead);
  png_read_info(png, info);
  png_uint_32 width = 0, height = 0;
  int bit_depth = 0, color_type = 0;
  png_get_IHDR(png, info, &width, &height, &bit_depth, &color_type, nullptr, nullptr, nullptr);
  if (int64_t{width} * height > state->max_pixels) {
    std::snprintf(state->message, sizeof(state->message),
                  "%ux%u pixels, more than %lld (the decompression-bomb limit)", width, height,
                  static_cast<long long>(state->max_pixels));
    png_longjmp(png, 1);
  }
  // cv::imdecode's IMREAD_COLOR (or IMREAD_GRAYSCALE) conversions, in its order.
  if (bit_depth == 16) png_set_strip_16(png);
  png_set_strip_alpha(png);
  if (color_type == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if ((color_type & PNG_COLOR_MASK_COLOR) == 0 && bit_depth < 8)
    png_set_expand_gray_1_2_4_to_8(png);
  const bool colour = (color_type & PNG_COLOR_MASK_COLOR) != 0;
  if (state->grey) {
    if (colour) png_set_rgb_to_gray(png, 1, 0.299, 0.587);
  } else if (colour) {
    png_set_bgr(png);
  } else {
    png_set_gray_to_rgb(png);
  }
  png_set_interlace_handling(png);
  png_read_update_info(png, info);
  const int channels = state->grey ? 1 : 3;
  if (png_get_rowbytes(png, info) != size_t(width) * channels)
    png_error(png, "unexpected row layout after conversion");
  state->width = static_cast<int>(width);
  state->height = static_cast<int>(height);
  try {
    state->pixels.create(state->height, state->width, state->grey ? CV_8UC1 : CV_8UC3);
    state->rows.resize(height);
  } catch (...) {  // out of memory: libpng's own memory goes first
    png_destroy_read_struct(&png, &info, nullptr);
    throw;
  }
  for (png_uint_32 y = 0; y < height; ++y) state->rows[y] = state->pixels.ptr<uchar>(int(y));
  png_read_image(png, state->rows.data());
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  return true;
}

// ---- JPEG encoding ---------------------------------------------------------------------------

// libjpeg-turbo straight from OpenCV's BGR rows (no colour conversion copy), into memory.
// Returns false with `error` set on failure. Only plain data lives across the setjmp.
bool EncodeBgrJpeg(const cv::Mat& image, int quality, unsigned char** data, unsigned long* size,
                   JpegErrorManager* manager) {
  jpeg_compress_struct info;
  info.err = jpeg_std_error(&manager->base);
  manager->base.error_exit = JpegErrorExit;
  if (setjmp(manager->jump)) {
    jpeg_destroy_compress(&info);
    return false;
  }
  jpeg_create_compress(&info);
  jpeg_mem_dest(&info, data, size);
  info.image_width = static_cast<JDIMENSION>(image.cols);
  info.image_height = static_cast<JDIMENSION>(image.rows);
  info.input_components = 3;
  info.in_color_space = JCS_EXT_BGR;
  jpeg_set_defaults(&info);  // 4:2:0 chroma, as OpenCV's and PIL's encoders by default
  jpeg_set_quality(&info, quality, TRUE);
  jpeg_start_compress(&info, TRUE);
  while (info.next_scanline < info.image_height) {
    JSAMPROW row = const_cast<JSAMPROW>(image.ptr<uchar>(static_cast<int>(info.next_scanline)));
    jpeg_write_scanlines(&info, &row, 1);
  }
  jpeg_finish_compress(&info);
  jpeg_destroy_compress(&info);
  return true;
}

}  // namespace

ImageFormat SniffImageFormat(const std::string& data) {
  const auto byte = [&](size_t k) { return static_cast<unsigned char>(data[k]); };
  if (data.size() > 3 && byte(0) == 0xFF && byte(1) == 0xD8 && byte(2) == 0xFF)
    return ImageFormat::kJpeg;
  if (data.size() > 8 && std::memcmp(data.data(), "\x89PNG\r\n\x1a\n", 8) == 0)
    return ImageFormat::kPng;
  return ImageFormat::kOther;
}

namespace {

DecodedImage Decode(const std::string& data, int scale, bool grey, const DecodeLimits& limits) {
  XVC_CHECK(scale == 1 || scale == 2 || scale == 4 || scale == 8,
            "decode scale must be 1, 2, 4 or 8");
  DecodedImage result;
  cv::Mat& out = grey ? result.grey : result.bgr;
  switch (SniffImageFormat(data)) {
    case ImageFormat::kJpeg: {
      JpegDecode state;
      const bool ok = DecodeJpeg(data, scale, grey, limits, &state);
      result.full_width = state.full_width;
      result.full_height = state.full_height;
      result.warning = state.manager.warning;
      if (!ok) {
        result.error =
            std::string("JPEG: ") + state.manager.message +
            (state.manager.data_ended_early ? " (the file is truncated or damaged)" : "");
        return result;
      }
      out = std::move(state.pixels);
      result.scale = scale;
      return result;
    }
    case ImageFormat::kPng: {
      PngDecode state;
      state.data = &data;
      state.grey = grey;
      state.max_pixels = limits.max_pixels;
      const bool ok = DecodePng(&state);
      result.warning = state.warning;
      if (!ok) {
        result.error = std::string("PNG: ") + state.message;
        return result;
      }
      out = std::move(state.pixels);
      result.full_width = state.width;
      result.full_height = state.height;
      return result;
    }
    case ImageFormat::kOther:
      break;
  }
  result.error = "neither a JPEG nor a PNG";
  return result;
}

}  // namespace

DecodedImage DecodeImageBgr(const std::string& data, int scale, const DecodeLimits& limits) {
  return Decode(data, scale, /*grey=*/false, limits);
}

DecodedImage DecodeImageGrey(const std::string& data, const DecodeLimits& limits) {
  return Decode(data, 1, /*grey=*/true, limits);
}

std::string EncodeJpeg(const cv::Mat& image, int quality) {
  XVC_CHECK(quality >= 1 && quality <= 100, "JPEG quality must be in 1-100");
  XVC_CHECK(!image.empty() && image.depth() == CV_8U && image.channels() == 3,
            "EncodeJpeg takes 8-bit BGR images");
  unsigned char* data = nullptr;
  unsigned long size = 0;
  JpegErrorManager manager;
  const bool ok = EncodeBgrJpeg(image, quality, &data, &size, &manager);
  std::string bytes = ok ? std::string(reinterpret_cast<const char*>(data), size) : std::string();
  std::free(data);
  if (!ok) throw std::runtime_error(std::string("JPEG encoding failed: ") + manager.message);
  return bytes;
}

}  // namespace xvc
