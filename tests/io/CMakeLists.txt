isocast_test(test_io SOURCES io_test_util.cpp nifti_test.cpp nrrd_test.cpp real_data_test.cpp cli_test.cpp
             identity_test.cpp file_access_test.cpp dicom_direct_test.cpp progress_test.cpp cli_dicom_info_test.cpp
             LIBS isocast_io isocast_image isocast_samples ZLIB::ZLIB nlohmann_json::nlohmann_json)
# The CLI tests run the isocast executable.
add_dependencies(test_io isocast)
